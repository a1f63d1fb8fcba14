# MCAP recorder (stack/record/recorder.py). Every key under bw/<robot>/ is recorded unless filtered.
output: logs/{robot}_{time}.mcap   # {robot}, {time} (local YYYYmmdd-HHMMSS), {node} are filled in
include: []                # glob patterns on the topic path (sim/*, */log) or full key (bw/*/sim/*); [] = all
exclude: []                # patterns left out (applied after include)
key_expr: ""               # Zenoh subscription; "" = bw/<robot>/**
chunk_size: 1048576        # bytes (uncompressed) per MCAP chunk
compression: zstd          # zstd | lz4 | none
flush_period_s: 0.5        # the open chunk is closed and flushed at least this often (data at risk on a crash)
split_size_mb: 0           # start a new file (name_000.mcap, name_001.mcap, ...) past this size; 0 = never
split_duration_s: 0        # ... or past this much time; 0 = never
fsync: false               # fsync at every flush (power-loss safety; costs I/O)
batch_period_s: 0.05       # the worker writes received messages in batches this often
queue_depth: 500000        # messages the subscription may hold before the worker writes them
duration_s: 0              # stop by itself after this many seconds; 0 = until SIGINT/SIGTERM
# Provenance for the "bushwhack" metadata record (the launcher fills these, or BW_* env vars do)
launch_file: ""
configs: {}
seeds: {}
class_names: []
