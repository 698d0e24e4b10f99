"""The optional parts: the core imports none of them, and a missing extra is named in one line."""

import subprocess
import sys

import pytest

from bcjax._util import extras


def _run(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, check=False)


def test_core_api_imports_no_optional_package():
    """import bcjax and the core names (fk, ik, refine, policy, load_policy, rollout, sde_loss) load no matplotlib,
    viser or torch. (PIL may come with mujoco-mjx's own import of trimesh where Pillow is installed.)"""
    r = _run(
        "import sys, bcjax\n"
        "for n in ('fk', 'ik', 'refine', 'policy', 'load_policy', 'rollout', 'sde_loss', 'load_panda', 'load_dataset'):\n"
        "    getattr(bcjax, n)\n"
        "print(sorted(m for m in ('matplotlib', 'viser', 'torch', 'pytorch_kinematics', 'selenium') if m in sys.modules))"
    )
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1] == "[]"


def test_require_returns_the_module():
    """require() of an installed module is that module."""
    import json

    assert extras.require("json", "a test") is json


@pytest.mark.parametrize("module, extra", [("viser", "view"), ("matplotlib.pyplot", "plot"), ("torch", "test")])
def test_missing_extra_names_the_extra(monkeypatch, module, extra):
    """A missing optional package raises MissingExtraError (a BcjaxError) naming `pip install 'bcjax[EXTRA]'`."""
    for name in {module, module.split(".")[0]}:  # importing it now fails as if not installed (also if loaded)
        monkeypatch.setitem(sys.modules, name, None)
    with pytest.raises(extras.MissingExtraError) as info:
        extras.require(module, "the thing")
    assert f"pip install 'bcjax[{extra}]'" in str(info.value)
    assert str(info.value).startswith(f"the thing needs {module.split('.')[0]}, which is not installed")
    import bcjax

    assert isinstance(info.value, bcjax.BcjaxError)


def test_view_without_viser_is_one_line_and_exit_1():
    """python -m bcjax.view with viser missing: exit 1, one line naming bcjax[view]."""
    r = _run(
        "import sys; sys.modules['viser'] = None\nfrom bcjax.view.__main__ import main\nsys.exit(main(['--port', '0']))"
    )
    assert r.returncode == 1
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert lines == [
        "error: the browser view (python -m bcjax.view) needs viser, which is not installed: pip install 'bcjax[view]'"
    ]


def test_eval_without_matplotlib_fails_before_any_work(tmp_path):
    """bcjax.eval with plots but no matplotlib: one line naming bcjax[plot], before any output is written."""
    r = _run(
        "import sys; sys.modules['matplotlib'] = None\n"
        "from bcjax.eval.cli import main\n"
        f"main(['--traj', 'square', '--checkpoint', {str(tmp_path / 'none')!r}, '--out', {str(tmp_path / 'out')!r}])"
    )
    assert r.returncode == 1
    assert r.stderr.strip().splitlines()[-1] == (
        "error: the evaluation's plots (--no-plots leaves them out) needs "
        "matplotlib, which is not installed: pip install 'bcjax[plot]'"
    )
    assert not (tmp_path / "out").exists()
