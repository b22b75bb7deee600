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
  # onnxruntime or openvino (services/inference/openvino_backend.py). OpenVINO's bf16 / INT8 need a CPU
  # with AVX-512-BF16 / AMX or VNNI; without them bf16 runs fp32 (logged). On the 2-core dev box (AMD
  # EPYC, no bf16 units) OpenVINO fp32 and ONNX Runtime fp32 were within noise (bench/bench_models.py).
  backend: onnxruntime
  openvino:
    precision: bf16
    threads: 2
    pin_threads: false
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
  # normalisation of the shipped model (models/shipped/forksense_edge.card.json); graphs hand the card's
  # input section to this service anyway (forksense up / demo), this copy serves standalone runs
  mean: [8.53307176426019, 0.04515182835422998, 0.03707374584353725, 0.7697857834013819, 1.2836236902290148, -0.007396325166743938, 0.02124703308449701, 0.4491531744207671]
  std: [8.159972856968755, 0.04126604570394706, 7.966051820994662, 8.538251424413911, 2.1230438469088404, 0.4570317223533246, 0.5627596696993143, 0.4715637211454703]
  height: 128
  width: 2048
  widths: [512, 1024, 2048]  # every 128-row Ouster mode (the model card's accepted widths)
