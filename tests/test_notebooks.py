"""The tutorial notebooks: committed clean, in sync with their generator, and executable.

* static checks (fast): every notebook is stripped (no outputs, execution_count None), equals
  what ``notebooks/make_notebooks.py`` renders, and has the common layout (title, guarded
  install cell, ``FAST`` switch; a Colab badge only once the generator names the repository);
* execution (slow): each notebook runs end to end with nbclient in a fresh kernel, with
  ``MRRD_FAST=1`` (small sizes) and ``JAX_PLATFORMS=cpu``, in a temporary working directory so
  the files it writes (GIF, PNG, training runs) never land in the repository. A failing cell
  raises ``nbclient.exceptions.CellExecutionError`` and fails the test.

The kernel must run this interpreter (so it imports this checkout's ``mrrd_jax``): the
``python3`` kernelspec is used when it resolves to ``sys.executable``; otherwise a kernelspec
pointing at ``sys.executable`` is written to a temporary directory put on ``JUPYTER_PATH``.
"""

from __future__ import annotations

import importlib.util
import os
import sys
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOK_DIR = ROOT / "notebooks"
NOTEBOOKS = ("01_quickstart.ipynb", "02_vmapped_evaluation.ipynb", "03_training.ipynb")
CELL_TIMEOUT_S = 600  # s per cell
KERNEL_START_TIMEOUT_S = 180  # s; the CI machine may be busy
TEST_KERNEL = "mrrd-jax-test-python"


def _read(name: str):
    return nbformat.read(NOTEBOOK_DIR / name, as_version=4)


def _generator():
    spec = importlib.util.spec_from_file_location("make_notebooks", NOTEBOOK_DIR / "make_notebooks.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


# ----------------------------------------------------------------------------------------------
# Static checks
# ----------------------------------------------------------------------------------------------


def test_the_three_notebooks_are_committed():
    found = sorted(p.name for p in NOTEBOOK_DIR.glob("*.ipynb"))
    assert found == sorted(NOTEBOOKS)


@pytest.mark.parametrize("name", NOTEBOOKS)
def test_committed_notebook_has_no_outputs(name):
    nb = _read(name)
    nbformat.validate(nb)
    code_cells = [c for c in nb.cells if c.cell_type == "code"]
    assert code_cells, f"{name}: no code cells"
    for i, cell in enumerate(code_cells):
        assert cell.get("outputs") == [], f"{name}: code cell {i} has outputs"
        assert cell.get("execution_count") is None, f"{name}: code cell {i} has execution_count {cell.execution_count}"


@pytest.mark.parametrize("name", NOTEBOOKS)
def test_committed_notebook_matches_its_generator(name):
    gen = _generator()
    built = gen.build_notebooks()
    assert set(built) == set(NOTEBOOKS)
    assert (NOTEBOOK_DIR / name).read_text(encoding="utf-8") == gen.render(built[name]), (
        f"{name} differs from notebooks/make_notebooks.py: run python notebooks/make_notebooks.py")


@pytest.mark.parametrize("name", NOTEBOOKS)
def test_notebook_layout(name):
    cells = _read(name).cells
    assert "OWNER/REPO" not in (NOTEBOOK_DIR / name).read_text(encoding="utf-8")  # no placeholder URL left
    badge = cells[0]
    assert badge.cell_type == "markdown" and badge.source.startswith("# ")
    if _generator().REPOSITORY_URL is None:  # no repository named: no badge, instructions instead
        assert "colab.research.google.com" not in badge.source and "pip install -e ." in badge.source
    install = cells[1]
    assert install.cell_type == "code"
    assert '%pip install -q "{MRRD_JAX_SOURCE}"' in install.source and "MRRD_JAX_SOURCE = " in install.source
    assert "cuda" not in install.source.split("%pip", 1)[1].split("\n", 1)[0].lower()  # no CUDA extra
    guard, pip_line = install.source.index("import mrrd_jax"), install.source.index("%pip")
    assert guard < pip_line and "except ImportError" in install.source  # installs only when the import fails
    assert 'FAST = os.environ.get("MRRD_FAST", "0") == "1"' in cells[2].source


def test_a_named_github_repository_gives_the_badge_and_the_install(monkeypatch):
    gen = _generator()
    monkeypatch.setattr(gen, "REPOSITORY_URL", "https://github.com/someone/mrrd-jax")
    badge, install = gen.header("01_quickstart.ipynb", "T", "intro")
    assert ("(https://colab.research.google.com/github/someone/mrrd-jax/blob/main/notebooks/01_quickstart.ipynb)"
            in badge.source)
    assert 'MRRD_JAX_SOURCE = "mrrd-jax @ git+https://github.com/someone/mrrd-jax"' in install.source


# ----------------------------------------------------------------------------------------------
# Execution
# ----------------------------------------------------------------------------------------------


def _runs_this_interpreter(argv0: str) -> bool:
    # jupyter_client replaces a bare "python" / "python3" / "python3.X" with sys.executable
    bare = {"python", f"python{sys.version_info[0]}", "python{}.{}".format(*sys.version_info[:2])}
    return argv0 in bare or os.path.abspath(argv0) == os.path.abspath(sys.executable)


@pytest.fixture(scope="module")
def kernel_name(tmp_path_factory):
    """"python3" when it runs sys.executable, else a temporary kernelspec that does."""
    from jupyter_client.kernelspec import KernelSpecManager, NoSuchKernel

    try:
        spec = KernelSpecManager().get_kernel_spec("python3")
        if spec.argv and _runs_this_interpreter(spec.argv[0]):
            yield "python3"
            return
    except NoSuchKernel:
        pass
    from ipykernel.kernelspec import write_kernel_spec

    jupyter_dir = tmp_path_factory.mktemp("jupyter")
    write_kernel_spec(jupyter_dir / "kernels" / TEST_KERNEL, overrides={"display_name": "mrrd-jax tests"})
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("JUPYTER_PATH", os.pathsep.join(filter(None, [str(jupyter_dir), os.environ.get("JUPYTER_PATH")])))
        assert KernelSpecManager().get_kernel_spec(TEST_KERNEL).argv[0] == sys.executable
        yield TEST_KERNEL


def _outputs(nb, output_type=None):
    return [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])
            if output_type is None or o.output_type == output_type]


def _mime_types(nb) -> set:
    return {m for o in _outputs(nb) for m in o.get("data", {})}


@pytest.mark.slow
@pytest.mark.parametrize("name", NOTEBOOKS)
def test_notebook_executes(name, kernel_name, tmp_path, monkeypatch):
    if not (ROOT / "mrrd_jax" / "assets" / "model" / "config.json").exists():
        pytest.skip("the bundled model is not exported (mrrd_jax/assets/model has no config.json)")
    monkeypatch.setenv("MRRD_FAST", "1")
    monkeypatch.setenv("JAX_PLATFORMS", "cpu")
    # the kernel imports this checkout even if another mrrd_jax is installed
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")])))
    nb = _read(name)
    client = nbclient.NotebookClient(nb, timeout=CELL_TIMEOUT_S, startup_timeout=KERNEL_START_TIMEOUT_S,
                                     kernel_name=kernel_name, resources={"metadata": {"path": str(tmp_path)}})
    client.execute()  # raises CellExecutionError on the first failing cell

    errors = _outputs(nb, "error")
    assert not errors, f"{name}: error outputs {[e.get('ename') for e in errors]}"
    install_out = "".join(o.get("text", "") for o in nb.cells[1].outputs)
    assert f"from {ROOT / 'mrrd_jax'}" in install_out, f"{name}: the kernel imported another mrrd_jax ({install_out!r})"
    assert "image/png" in _mime_types(nb), f"{name}: no figure was displayed"
    if name == "01_quickstart.ipynb":
        assert not (tmp_path / "quickstart.gif").exists()  # written to a temporary folder, not the working one
        assert "image/gif" in _mime_types(nb)
    elif name == "02_vmapped_evaluation.ipynb":
        assert (tmp_path / "planning_times.png").stat().st_size > 0
    elif name == "03_training.ipynb":
        assert (tmp_path / "mrrd_runs" / "planner_fast" / "config.json").is_file()
        assert (tmp_path / "mrrd_runs" / "synthetic_fast" / "history.json").is_file()
