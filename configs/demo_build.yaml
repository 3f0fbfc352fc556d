# indoor-prep build-shards --config: the build of a `make-demo` world of the defaults (the demo's).
# Every frame with both sources a target, sources ±1 frame (so 3 frames a scene give a sample);
# superpixels at 160×128 (5× faster, ample for the demo's 96×64 network); the exact depth kept for
# validation and the layout prior. Keys are the build's fields, by section or flat.
sampling:
  stride: 1
  source_offset: 1
shards:
  with_depth: true
superpixels:
  resolution: 160x128
