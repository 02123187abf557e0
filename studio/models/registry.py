"""The backend registry: one `Backend` entry per spec prefix, and the one place that reads the entries.

A backend is data, as open_clip's architectures are: the spec parser, the factory, the weights status, the error
that lists the spec forms, `studio models` and the app's Model tab all read the same entry, so adding a backend is
adding one entry to `studio.models.BACKENDS` (or calling `register`) plus the backend's own module.

The loader and the locator are named as "module:function" strings and imported only when called: importing
`studio.models` imports no backend module and no model library, so the robot's runtime and `studio models` start
fast and run where torch is not installed.

Nothing here imports torch, open_clip or transformers.
"""

from __future__ import annotations

import importlib
import importlib.util
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, NamedTuple

KINDS = ("itr", "vqa")


class SpecError(ValueError):
    """A model spec that names no known form; the message lists the forms."""


class MissingLibraryError(RuntimeError):
    """A model needs a library this install lacks (torch on a robot installed without the [torch] extra).

    A RuntimeError, not an ImportError, so the CLI prints its message rather than a traceback; the message names
    the model, the missing module and the pip line that adds it.
    """

    def __init__(self, spec: str, module: str, extra: str):
        self.spec, self.module, self.extra = spec, module, extra
        super().__init__(
            f"model '{spec}' needs the Python package '{module}', which is not installed here. Install the "
            f"'{extra}' extra: pip install 'state-studio[{extra}]' ({_BRINGS.get(extra, 'see pyproject.toml')}; "
            "see the README's robot installs)" + (_LIGHT_WAY if extra == "torch" else "")
        )


#: the torch-free way, for a robot that should not carry torch
_LIGHT_WAY = (
    ". The light way, without torch: export the recognizer with its image tower as ONNX where torch is "
    "installed (`studio export PROJECT -o FILE.json --onnx`), copy FILE.json and FILE.onnx to the robot and install "
    "pip install 'state-studio[onnx]'"
)

_BRINGS = {
    "torch": "it brings torch, torchvision, open_clip and transformers",
    "onnx": "it brings onnxruntime",
}


@dataclass(frozen=True)
class ModelSpec:
    """A parsed spec string: backend prefix, what follows the colon, and the task kind ("itr" or "vqa")."""

    backend: str
    target: str
    kind: str

    def __str__(self) -> str:
        return f"{self.backend}:{self.target}"


class Known(NamedTuple):
    """One row of `studio models`: a spec worth listing, what the paper used it for, and what it needs."""

    spec: str
    stands_for: str
    needs: str


@dataclass(frozen=True)
class Backend:
    """Everything State Studio needs to know about one spec prefix.

    name      the prefix before the colon ("openclip" in openclip:ViT-B-32/openai)
    kind      "itr" or "vqa"; or a mapping target → kind when the targets are a closed set (tiny:itr, tiny:vqa)
    load      "module:function"; function(spec: ModelSpec, device: str | None) -> ITRScorer | VQAScorer, which
              finds the weights (downloading them when allowed) and raises MissingWeightsError or ModelLoadError
    locate    "module:function"; function(spec: ModelSpec) -> str, where the weights are on this disk (never the
              network, and cheap: `studio models` calls it for every listed spec); raises MissingWeightsError
    forms     (form, what it is) pairs for the unknown-spec message and `studio models`
    known     Known rows for `studio models` and the Model tab's list (may be empty)
    check     optional target check: returns why a target is malformed, or None when it is fine
    requires  top-level modules the loader imports; one missing raises MissingLibraryError before loading
    extra     the pyproject extra that installs `requires`
    """

    name: str
    kind: str | Mapping[str, str]
    load: str
    locate: str
    forms: tuple[tuple[str, str], ...]
    known: tuple[Known, ...] = ()
    check: Callable[[str], str | None] | None = None
    requires: tuple[str, ...] = ("torch",)
    extra: str = "torch"

    def __post_init__(self) -> None:
        kinds = self.kind.values() if isinstance(self.kind, Mapping) else [self.kind]
        if not self.name or ":" in self.name or self.name != self.name.strip().lower():
            raise ValueError(f"backend {self.name!r}: the name must be a lower-case prefix without ':'")
        if any(k not in KINDS for k in kinds):
            raise ValueError(
                f"backend {self.name!r}: kind must be one of {KINDS} (or a mapping target → kind), not {self.kind!r}"
            )
        for hook in (self.load, self.locate):
            if hook.count(":") != 1:
                raise ValueError(f"backend {self.name!r}: {hook!r} must read 'module:function'")

    def kind_of(self, target: str) -> str | None:
        """The kind a target of this backend has; None for a target outside a closed set."""
        return self.kind.get(target) if isinstance(self.kind, Mapping) else self.kind

    def missing_module(self) -> str | None:
        """The first module of `requires` this install lacks, found without importing anything."""
        for module in self.requires:
            try:
                if importlib.util.find_spec(module) is None:
                    return module
            except (ImportError, ValueError):  # a blocked or half-removed package counts as missing
                return module
        return None


def call(hook: str, *args: Any, **kwargs: Any) -> Any:
    """Import "module:function" and call it (hooks stay unimported until used)."""
    module, _, function = hook.partition(":")
    return getattr(importlib.import_module(module), function)(*args, **kwargs)


class Registry:
    """Backends by name, in the order they were registered (the order of the spec forms and of `studio models`)."""

    def __init__(self, backends: list[Backend] | tuple[Backend, ...] = ()):
        self._by_name: dict[str, Backend] = {}
        for b in backends:
            self.register(b)

    def register(self, backend: Backend, *, replace: bool = False) -> Backend:
        if backend.name in self._by_name and not replace:
            raise ValueError(f"a backend named {backend.name!r} is registered already (pass replace=True)")
        self._by_name[backend.name] = backend
        return backend

    def __getitem__(self, name: str) -> Backend:
        return self._by_name[name]

    def __contains__(self, name: object) -> bool:
        return name in self._by_name

    def __iter__(self):
        return iter(self._by_name.values())

    def names(self) -> list[str]:
        return list(self._by_name)

    def forms(self) -> list[tuple[str, str]]:
        return [form for b in self for form in b.forms]

    def spec_error(self, spec: str, why: str) -> SpecError:
        listed = "\n".join(f"  {form:<28} {what}" for form, what in self.forms())
        return SpecError(f"unknown model spec {spec!r}: {why}. Known forms:\n{listed}")

    def parse(self, spec: str) -> tuple[ModelSpec, Backend]:
        """Split and check a spec string without loading or importing anything."""
        if not isinstance(spec, str) or ":" not in spec:
            raise self.spec_error(str(spec), "expected BACKEND:TARGET")
        name, target = spec.split(":", 1)
        name, target = name.strip().lower(), target.strip()
        if name not in self._by_name:
            raise self.spec_error(spec, f"no backend named {name!r}")
        backend = self._by_name[name]
        if not target:
            raise self.spec_error(spec, "nothing after the colon")
        kind = backend.kind_of(target)
        if kind is None:
            choices = " and ".join(f"{name}:{t}" for t in backend.kind)
            raise self.spec_error(spec, f"{name} models are {choices}")
        why = backend.check(target) if backend.check else None
        if why:
            raise self.spec_error(spec, why)
        return ModelSpec(name, target, kind), backend
