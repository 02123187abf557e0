"""Benchmarks: modules that measure and print a table (`python -m studio.bench`), never timed assertions.

`studio.bench.ga` times the GA engines; `studio.bench.startup` the CLI's start-up (`studio models`); `studio.bench.runtime`, when present, times the recognizer runtime.
"""
