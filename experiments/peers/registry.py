"""The one registry of the peers: stable keys (the rows' method and the JSON key), display
labels, the optional extra each needs, and how each is built from ``[compare]``.

Import-light on purpose (no AALpy, no flax): ``CompareConfig`` asks it which extras a config
needs before any fold work, and the report asks it for labels.
"""

from __future__ import annotations

import dataclasses
import importlib
import importlib.util
from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from experiments.config import CompareConfig
    from experiments.peers.protocol import Peer

__all__ = ["PEERS", "PeerSpec", "Registry"]


@dataclasses.dataclass(frozen=True)
class PeerSpec:
    """One peer: ``key`` (stable, lower case), ``label`` (shown in tables), ``module`` (the
    optional dependency it imports), ``extra`` (the pip extra that installs it) and ``make``
    ("module:function" building the peer from a ``CompareConfig``, imported on use)."""

    key: str
    label: str
    module: str
    extra: str
    make: str

    def build(self, cfg: CompareConfig) -> Peer:
        """The peer with ``cfg``'s settings."""
        mod, fn = self.make.split(":")
        factory: Callable[[CompareConfig, PeerSpec], Peer] = getattr(
            importlib.import_module(mod), fn
        )
        return factory(cfg, self)

    def installed(self) -> bool:
        """Whether its optional dependency can be imported (without importing it)."""
        try:
            return importlib.util.find_spec(self.module) is not None
        except (ImportError, ValueError):
            return False

    @property
    def install(self) -> str:
        """The command that installs its extra."""
        return f"pip install -e '.[{self.extra}]' in the checkout"


class Registry:
    """Peers by key, in registration order; a key or label given twice is an error."""

    def __init__(self, specs: tuple[PeerSpec, ...] = ()):
        self._specs: dict[str, PeerSpec] = {}
        for s in specs:
            self.register(s)

    def register(self, spec: PeerSpec) -> PeerSpec:
        if spec.key in self._specs:
            raise ValueError(f"peers: key {spec.key!r} is registered twice")
        if any(s.label == spec.label for s in self._specs.values()):
            raise ValueError(f"peers: label {spec.label!r} is registered twice")
        if not spec.key or spec.key != spec.key.lower() or not spec.key.isidentifier():
            raise ValueError(f"peers: key {spec.key!r} must be a lower-case identifier")
        self._specs[spec.key] = spec
        return spec

    def __getitem__(self, key: str) -> PeerSpec:
        try:
            return self._specs[key]
        except KeyError:
            raise KeyError(
                f"peers: unknown peer {key!r}; registered: {list(self._specs)}"
            ) from None

    def __contains__(self, key: object) -> bool:
        return key in self._specs

    def __iter__(self) -> Iterator[str]:
        return iter(self._specs)

    def __len__(self) -> int:
        return len(self._specs)

    def label(self, method: str) -> str:
        """The display label of a peer's key; any other method name is its own label."""
        spec = self._specs.get(method)
        return method if spec is None else spec.label

    def missing_extra(self, keys) -> str | None:
        """One line naming the first missing extra among the peers ``keys`` and its install
        command, or None when every one is installed."""
        for k in keys:
            s = self[k]
            if not s.installed():
                return (
                    f"[compare] asks for {s.label} ({k!r}), which needs the optional extra "
                    f"{s.extra!r} ({s.module} is not installed): {s.install}"
                )
        return None


PEERS = Registry(
    (
        PeerSpec(
            "ioalergia", "AALpy IOAlergia", "aalpy", "aalpy", "experiments.peers.ioalergia:make"
        ),
        PeerSpec("lstm", "LSTM", "flax", "peers", "experiments.peers.recurrent:make"),
        PeerSpec("gru", "GRU", "flax", "peers", "experiments.peers.recurrent:make"),
    )
)
