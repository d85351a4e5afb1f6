"""The short source positions of ``tacrack.solvers.taichi_compile`` (installed by
``tacrack.demo.init_taichi`` and by conftest): kernels compile and run as before, and a
compile error still names the file, the line and the source of the faulty statement."""
import inspect
import os
import subprocess
import sys

import pytest
import taichi as ti

from tacrack.solvers import taichi_compile


def test_installed_and_kernels_still_compute():
    from taichi.lang.ast.ast_transformer_utils import ASTTransformerContext
    assert taichi_compile.quicker_compiles()
    assert ASTTransformerContext.get_pos_info is taichi_compile._short_position

    @ti.kernel
    def triangular(n: ti.i32) -> ti.i64:
        total = ti.i64(0)
        for i in range(n + 1):
            total += i
        return total

    assert triangular(1000) == 1000 * 1001 // 2  # closed form n (n + 1) / 2


def test_a_compile_error_still_says_where():
    @ti.kernel
    def broken() -> ti.f64:
        return undefined_name_for_the_test + 1.0  # noqa: F821

    with pytest.raises(Exception) as info:
        broken()
    message = str(info.value)
    line = inspect.getsourcelines(broken.__wrapped__ if hasattr(broken, "__wrapped__")
                                  else broken)[1]
    assert __file__ in message
    assert "undefined_name_for_the_test" in message
    assert "in broken" in message
    assert any(f"line {k}" in message for k in range(line, line + 4))


def test_full_positions_on_request():
    """TACRACK_TAICHI_POSITIONS=full leaves Taichi's own positions (a fresh process)."""
    code = ("from tacrack.solvers import taichi_compile as t; "
            "from taichi.lang.ast.ast_transformer_utils import ASTTransformerContext as C; "
            "print(t.quicker_compiles(), C.get_pos_info is t._short_position)")
    env = dict(os.environ, TACRACK_TAICHI_POSITIONS="full")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         check=True).stdout.split()[-2:]
    assert out == ["False", "False"]
