# TLS on every link. Make a CA and a certificate for "localhost" (README, "TLS"; the recipe writes
# logs/tls/), or point the paths at your own. The first process takes the hub over TLS, the others
# connect to it over TLS and gossip meshes them, as in default.yaml. For two hosts, put a host's
# address in `hub`/`connect` and issue certificates for those names.
mode: peer
hub: tls/localhost:7451
listen: [tls/localhost:0]
connect: []
multicast_scouting: false
zenoh:                           # raw Zenoh settings (json5 paths), passed through unchanged
  transport/link/tls/root_ca_certificate: logs/tls/ca.pem
  transport/link/tls/listen_private_key: logs/tls/server-key.pem
  transport/link/tls/listen_certificate: logs/tls/server.pem
