# Zenoh settings for one machine (the safe default): peer mode, loopback only, no multicast.
# The first Bushwhack process on the machine (normally the launcher) listens on `hub`; every other
# process listens on an ephemeral loopback port and connects to the hub; gossip then meshes the
# peers directly, so traffic does not go through the hub.
mode: peer
hub: tcp/127.0.0.1:7447
listen: [tcp/127.0.0.1:0]
connect: []
multicast_scouting: false
