"""Scoring: images and prompts to score matrices, cached on disk so nothing asks a model twice.

- scores: the RGB-shifted copies, the ITR similarity and VQA answer matrices, the cache keys;
- cache: the disk cache, storing arrays and JSON only (never a pickle);
- ray_pool: the same work on a Ray actor pool, the driver still writing the one cache.
"""
