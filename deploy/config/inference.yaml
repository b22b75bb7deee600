# Inference service on the GPU unit: both sensors in one batch of 2, TensorRT > CUDA > CPU.
# The input section must equal the preprocessing's config and the shipped model's card (checked at start).
vehicle: fk1
pairing:
  sensors: [front, rear_down]
  tolerance_ms: 50      # PTP-synchronised sensors: the same 10 Hz scan is well inside this
  deadline_ms: 50       # after this a lone sensor runs alone (partial batch)
  clock_jump_ms: 1000
runtime:
  model_path: null      # the one model under models/shipped/
  providers: [TensorrtExecutionProvider, CUDAExecutionProvider, CPUExecutionProvider]
  provider_options:
    TensorrtExecutionProvider:
      # fp16 is off: the paper-form attention scales features to ~1e-6 (models/README.md)
      trt_fp16_enable: "False"
      trt_engine_cache_enable: "True"
      trt_engine_cache_path: /tmp/forksense_trt_cache
  io_binding: true
  warmup_runs: 3
input:
  channels: [range, reflectivity, x, y, z, nx, ny, nz]
  # normalisation of the shipped model (models/shipped/forksense_xs.card.json); graphs hand the card's
  # input section to this service anyway (forksense up / demo), this copy serves standalone runs
  mean: [10.899425859940452, 0.09315214783836907, 1.3689356176901566, 1.2084183299139108, 1.1101639102019292, 0.053778315542548964, -0.08759765189621564, 0.46802332615082537]
  std: [10.17932230994064, 0.08641453953473639, 9.978942395480262, 10.876471517146982, 2.062255569505589, 0.4833976582203993, 0.5523381967613539, 0.4510755921014323]
  height: 128
  width: 2048
  widths: [512, 1024, 2048]  # every 128-row Ouster mode (the model card's accepted widths)
