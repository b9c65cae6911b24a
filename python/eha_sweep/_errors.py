"""The package's exceptions."""

from __future__ import annotations

__all__ = ["InputError"]


class InputError(ValueError):
    """Bad input, as ``eha-sweep`` refuses it with exit status 2.

    ``file`` is the file the problem is in (``"command line"`` for a flag
    or argument of :func:`eha_sweep.run`, ``"inputs"`` for the inputs of
    :meth:`eha_sweep.Case.evaluate`), ``key`` the key path in it
    (``parameters.eta_v``, ``uncertain.k_fwp.pm``, or the flag or input
    name; empty where the problem is the whole file), and ``message`` what
    is wrong and what is allowed. ``str(e)`` is the line the CLI prints.
    """

    def __init__(self, file: str, key: str, message: str):
        self.file = file
        self.key = key
        self.message = message
        super().__init__(self._text())

    def _text(self) -> str:
        if self.key:
            return f"{self.file}: `{self.key}`: {self.message}"
        return f"{self.file}: {self.message}"

    def __str__(self) -> str:
        return self._text()

    def __reduce__(self):
        return (type(self), (self.file, self.key, self.message))
