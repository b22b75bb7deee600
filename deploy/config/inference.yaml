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
  # normalisation of the shipped model (models/shipped/forksense_edge.card.json); graphs hand the card's
  # input section to this service anyway (forksense up / demo), this copy serves standalone runs
  mean: [8.53307176426019, 0.04515182835422998, 0.03707374584353725, 0.7697857834013819, 1.2836236902290148, -0.007396325166743938, 0.02124703308449701, 0.4491531744207671]
  std: [8.159972856968755, 0.04126604570394706, 7.966051820994662, 8.538251424413911, 2.1230438469088404, 0.4570317223533246, 0.5627596696993143, 0.4715637211454703]
  height: 128
  width: 2048
  widths: [512, 1024, 2048]  # every 128-row Ouster mode (the model card's accepted widths)
