# Two (or more) hosts forming one stack. On host A (e.g. the simulator) listen on the LAN address;
# on host B (e.g. the controller) connect to it. Replace 192.0.2.10 with host A's address.
# Host B uses the same file with `listen` on its own address (or tcp/127.0.0.1:0) and `connect`
# naming host A. Nothing leaves loopback unless a file like this says so.
mode: peer
hub: tcp/127.0.0.1:7447          # local hub for the processes on this host
listen: [tcp/192.0.2.10:7450]
connect: [tcp/192.0.2.11:7450]
multicast_scouting: false
