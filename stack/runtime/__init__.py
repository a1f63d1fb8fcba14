"""The only package that imports zenoh: sessions, the Node base, typed pub/sub, parameters, clock,
lockstep, liveliness and logging over Zenoh."""
