# TLS between hosts. Create a CA and a certificate for each host (see README, "TLS"), then point
# these paths at them. `bushwhack` resolves relative paths against the folder you run it from.
# Loopback TLS works as-is with the files the README's recipe writes to logs/tls/.
mode: peer
hub: null
listen: [tls/localhost:7451]
connect: []
multicast_scouting: false
zenoh:                           # raw Zenoh settings (json5 paths), passed through unchanged
  transport/link/tls/root_ca_certificate: logs/tls/ca.pem
  transport/link/tls/listen_private_key: logs/tls/server-key.pem
  transport/link/tls/listen_certificate: logs/tls/server.pem
