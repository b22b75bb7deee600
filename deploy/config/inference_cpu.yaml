# Inference service on a CPU-only edge unit (the 2-core demo box): CPU provider only, both cores for the
# model, no spinning threads (other services share the cores). Measured on the 2-core dev box with the
# shufflenet_xs network (bench/bench_inference.py, load ~2.5): dual inference ~510-550 ms at 128x2048
# (~1.8 Hz), ~250 ms at 128x1024 (~4 Hz). The safety config's perception period must say so.
vehicle: fk1
pairing:
  sensors: [front, rear_down]
  tolerance_ms: 50
  deadline_ms: 50
runtime:
  model_path: null
  providers: [CPUExecutionProvider]
  io_binding: true
  warmup_runs: 1
  tuning:
    intra_op_threads: 2
    inter_op_threads: 1
    graph_optimization: all
    memory_arena: true
    allow_spinning: false
input:
  channels: [range, reflectivity, x, y, z, nx, ny, nz]
  height: 128
  width: 2048
