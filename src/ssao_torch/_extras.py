"""Optional dependencies: a clear ``ImportError`` that names the extra to install."""

from __future__ import annotations

import importlib
from types import ModuleType

__all__ = ["require"]


def require(module: str, extra: str) -> ModuleType:
    """Import ``module`` or raise an ImportError naming the ``extra`` that provides it.

    Example:
        >>> require("math", "core").__name__
        'math'
    """
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise ImportError(
            f"this part of ssao_torch needs {module!r}, which is not installed; "
            f'install it with: pip install "ssao-torch[{extra}]"'
        ) from exc
