"""Named registries (controllers, scenarios, plants), in the manner of mujoco_playground's registry.

A registry maps a name to an entry in registration order; an entry's position is its index,
the integer a batch carries per row (``lax.switch`` picks the branch), so adding an entry is one
``register`` call in the module that defines it and no edit anywhere else. Unknown names raise
``ValueError`` naming the field and the choices.
"""

from __future__ import annotations

from typing import Generic, Iterator, TypeVar

T = TypeVar("T")


class Registry(Generic[T]):
    """An ordered name -> entry map; ``kind`` names the field in error messages."""

    def __init__(self, kind: str):
        self.kind = kind
        self._entries: dict[str, T] = {}

    def register(self, name: str, entry: T, replace: bool = False) -> T:
        if name in self._entries and not replace:
            raise ValueError(f"{self.kind}: {name!r} is registered already")
        self._entries[name] = entry
        return entry

    def unregister(self, name: str) -> None:
        self._entries.pop(name, None)

    def get(self, name: str) -> T:
        try:
            return self._entries[str(getattr(name, "value", name))]
        except KeyError:
            raise ValueError(f"{self.kind}: unknown {self.kind} {str(getattr(name, 'value', name))!r}; choose from "
                             f"{', '.join(self._entries)}") from None

    def index(self, name: str) -> int:
        self.get(name)
        return list(self._entries).index(str(getattr(name, "value", name)))

    def names(self) -> tuple[str, ...]:
        return tuple(self._entries)

    def entries(self) -> tuple[T, ...]:
        return tuple(self._entries.values())

    def __contains__(self, name) -> bool:
        return str(getattr(name, "value", name)) in self._entries

    def __iter__(self) -> Iterator[str]:
        return iter(self._entries)

    def __len__(self) -> int:
        return len(self._entries)

    def signature(self) -> tuple:
        """What a compiled program depends on: the names and entries, in order."""
        return tuple((k, id(v)) for k, v in self._entries.items())
