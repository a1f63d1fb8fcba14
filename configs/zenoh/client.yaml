# Client mode: every process talks only to a Zenoh router (zenohd) at a known endpoint.
mode: client
hub: null
listen: []
connect: [tcp/127.0.0.1:7446]
multicast_scouting: false
