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
      # fp16 is off: the paper-form attention scales features to ~1e-6 (REFERENCE.md section 1)
      trt_fp16_enable: "False"
      trt_engine_cache_enable: "True"
      trt_engine_cache_path: /tmp/forksense_trt_cache
  io_binding: true
  warmup_runs: 3
input:
  channels: [range, reflectivity, x, y, z, nx, ny, nz]
  height: 128
  width: 2048
