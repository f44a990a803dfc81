"""`with` support for the objects of this package that own a resource and have a `close()`."""

from __future__ import annotations

from types import TracebackType
from typing import Self

__all__ = ['Closing']


class Closing:
    """Mixin: `with obj:` calls `obj.close()` on the way out, whatever happened inside."""

    def close(self) -> None:  # pragma: no cover - every user defines it
        raise NotImplementedError

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
