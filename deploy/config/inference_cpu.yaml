# Inference service on a CPU-only edge unit (the 2-core demo box): CPU provider only, both cores for the
# model, no spinning threads (other services share the cores). Expect ~2 Hz: the safety config must say so.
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
