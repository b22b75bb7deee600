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
  # normalisation of the shipped model (models/shipped/forksense_xs.card.json); graphs hand the card's
  # input section to this service anyway (forksense up / demo), this copy serves standalone runs
  mean: [10.899425859940452, 0.09315214783836907, 1.3689356176901566, 1.2084183299139108, 1.1101639102019292, 0.053778315542548964, -0.08759765189621564, 0.46802332615082537]
  std: [10.17932230994064, 0.08641453953473639, 9.978942395480262, 10.876471517146982, 2.062255569505589, 0.4833976582203993, 0.5523381967613539, 0.4510755921014323]
  height: 128
  width: 2048
  widths: [512, 1024, 2048]  # every 128-row Ouster mode (the model card's accepted widths)
