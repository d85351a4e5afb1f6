import pytest
import taichi as ti


@pytest.fixture(scope="session", autouse=True)
def taichi_cpu():
    """Taichi on its CPU backend, once for the whole test session (library modules never call ti.init)."""
    from tacrack.solvers.taichi_compile import quicker_compiles
    quicker_compiles()  # as tacrack.demo.init_taichi does
    ti.init(arch=ti.cpu, default_fp=ti.f64, random_seed=0, offline_cache=True, log_level=ti.WARN)
    yield
