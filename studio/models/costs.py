"""What each listed open_clip architecture costs, as data: `studio models` and the Model tab show it without
importing torch.

Parameter counts are open_clip's own (`create_model`, before MobileCLIP's re-parameterisation; a test rebuilds each
architecture on torch's meta device and checks them). `cpu_ms` is the median CPU time of one runtime `predict`
(N_rand = 5 copies of a 480×640 frame through the image tower) measured by `python -m studio.bench.models` on the
machine named in MEASURED_ON, random weights of the real architecture; rerun it on the robot's own CPU, since
these figures scale with the machine (and its load) far more than with anything here.
"""

from __future__ import annotations

from typing import NamedTuple


class Cost(NamedTuple):
    arch: str
    tag: str
    image_size: int
    params_image: int  # the image tower: what a robot runs for every copy
    params_total: int
    cpu_ms: float | None  # ms per predict, N_rand 5 (None: not measured)
    note: str = ""


#: how and where cpu_ms was measured
MEASURED_ON = (
    "python -m studio.bench.models (make bench) on 2026-12-14: one torch thread, process CPU time, an Intel Xeon VM "
    "with 2 CPUs shared with other work (load average 6-10), torch 2.14.1; see docs/benchmarks.md"
)
BASELINE = "ViT-B-32"

COSTS: dict[str, Cost] = {
    c.arch: c
    for c in (
        Cost("ViT-B-32", "openai", 224, 87_849_216, 151_277_313, 563, "the paper's CLIP"),
        Cost("MobileCLIP2-S0", "dfndr2b", 256, 11_406_976, 74_835_073, 538),
        Cost("MobileCLIP2-S2", "dfndr2b", 256, 35_815_232, 99_243_329, 1429),
        Cost("MobileCLIP2-B", "dfndr2b", 224, 86_349_056, 149_777_153, 1940),
        Cost("PE-Core-B-16", "meta", 224, 93_673_984, 447_660_545, 2183),
        Cost("EVA02-B-16", "merged2b_s8b_b131k", 224, 86_263_040, 149_691_137, 2339),
        Cost(
            "ViT-B-16-SigLIP2",
            "webli",
            224,
            92_884_224,
            375_187_970,
            1891,
            "tokenizer from the Hub: only the image side runs offline; sigmoid head, but E_ITR uses the cosine",
        ),
    )
}


def params_m(n: int) -> str:
    return f"{n / 1e6:.1f} M"


def cost_of(spec: str) -> Cost | None:
    """The row for an `openclip:` or `openclip-random:` spec of a listed architecture and tag, else None."""
    backend, _, target = spec.partition(":")
    if backend not in ("openclip", "openclip-random"):
        return None
    arch, _, tag = target.partition("/")
    c = COSTS.get(arch)
    return c if c is not None and c.tag == tag else None


def describe(c: Cost) -> str:
    """One line for `studio models`: parameters and the measured milliseconds."""
    ms = (
        f"~{c.cpu_ms:.0f} ms per predict (N_rand 5, CPU)"
        if c.cpu_ms is not None
        else "ms per predict: not measured"
    )
    return f"{params_m(c.params_image)} image-tower params ({params_m(c.params_total)} in all), {ms}"
