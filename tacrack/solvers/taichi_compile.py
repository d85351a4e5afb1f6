"""A cheaper source position for every node Taichi compiles (docs/benchmarks.md, "The
rebuilds, the compiles, the kept geometry and OpenBLAS threads").

Taichi 1.7 turns each kernel's Python AST into its IR on every process start, even when the
offline cache then finds the compiled kernel, and for every AST node it formats a source
position with a caret line under the code, wrapped by ``textwrap`` to 80 columns
(``ASTTransformerContext.get_pos_info``). Only an error message ever shows it. For this
project's kernels that formatting is about 40 % of the transform: ~3 s of a run's start at
n = 32 (7.3-7.6 s -> 4.3-4.6 s to the end of the first relaxation, measured side by side).
``quicker_compiles`` replaces it with the same position without the caret line: file, line,
function and that line of source, so a compile error still says where. Set
``TACRACK_TAICHI_POSITIONS=full`` to keep Taichi's own (carets included).
"""
from __future__ import annotations

import os

_INSTALLED = False


def _short_position(self, node) -> str:
    line = node.lineno + self.lineno_offset
    src = self.src[node.lineno - 1] if 0 < node.lineno <= len(self.src) else ""
    return f'File "{self.file}", line {line}, in {self.func.func.__name__}:\n{src}\n'


def quicker_compiles() -> bool:
    """Install the short source position (once per process); returns whether it is in use.
    Leaves Taichi as it is where ``TACRACK_TAICHI_POSITIONS=full`` or where this Taichi has
    no ``ASTTransformerContext.get_pos_info`` (another version: nothing to replace)."""
    global _INSTALLED
    if _INSTALLED:
        return True
    if os.environ.get("TACRACK_TAICHI_POSITIONS", "").lower() == "full":
        return False
    try:
        from taichi.lang.ast.ast_transformer_utils import ASTTransformerContext
    except ImportError:
        return False
    if not callable(getattr(ASTTransformerContext, "get_pos_info", None)):
        return False
    ASTTransformerContext.get_pos_info = _short_position
    _INSTALLED = True
    return True
