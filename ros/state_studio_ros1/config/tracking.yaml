# ~private parameters of the node (every `studio ros1` flag has one: docs/robot.md). Leave a tracking value out
# (or set .nan) to keep the recognizer file's own; these win over the command line.
image_type: auto       # raw, compressed (or auto: by the topic name), any (either, read per connection)
watch_files: true      # reload a recognizer when its file changes
# min_dwell: 0.5       # seconds a new state must hold (docs/robot.md: choosing --min-dwell / --ema-alpha)
# ema_alpha: 0.5
