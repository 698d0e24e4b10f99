"""bcjax.cli: flags generated from the config dataclasses, with help from their documentation."""

import bcjax  # noqa: F401, I001  (first: sets XLA_FLAGS before jax starts)

import dataclasses
import math
import subprocess
import sys

import pytest

from bcjax._util import cli
from bcjax.bench.config import Config as BenchConfig
from bcjax.data.builder import DataConfig
from bcjax.draw import DrawConfig
from bcjax.eval.config import EvalConfig
from bcjax.sim.sde import SDEConfig
from bcjax.train.config import TrainConfig
from bcjax.view.server import ViewConfig

CONFIGS = [TrainConfig, DataConfig, EvalConfig, BenchConfig, DrawConfig, ViewConfig]


def _flat_fields(cls):
    for f in dataclasses.fields(cls):
        tp = cli._unwrap_optional(__import__("typing").get_type_hints(cls)[f.name])[0]
        if dataclasses.is_dataclass(tp):
            yield from _flat_fields(tp)
        else:
            yield cls, f


@pytest.mark.parametrize("cls", CONFIGS, ids=lambda c: c.__name__)
def test_every_field_is_documented_in_the_help(cls):
    """Every field of every entry point's config (nested ones too) has its docstring text in --help."""
    text = cli.build_parser(cls, "prog").format_help()
    flat = " ".join(text.split())
    for owner, f in _flat_fields(cls):
        doc = cli.field_docs(owner)[f.name]
        assert " ".join(doc.split())[:40] in flat, (owner.__name__, f.name)


def test_field_docs_reads_continuation_lines():
    """field_docs joins a field's continuation lines and stops at the next field."""
    docs = cli.field_docs(EvalConfig)
    assert docs["points"].startswith("Square: points per side") and docs["points"].endswith("as the file holds).")
    assert docs["file"].startswith("Freehand: CSV or JSON")


def test_undocumented_field_is_an_error():
    """A config field missing from the Attributes: section fails when the parser is built."""

    @dataclasses.dataclass(frozen=True)
    class C:
        """Attributes:
            a: documented.
        """

        a: int = 1
        b: int = 2

    with pytest.raises(TypeError, match="C.b has no entry"):
        cli.build_parser(C, "p")


def test_nested_flags_and_round_trip():
    """TrainConfig's nested SDE options keep their flat flags, and asdict -> from_dict is the identity."""
    cfg = cli.parse(TrainConfig, ["--sigma", "0.25", "--horizon", "7", "--sde-samples", "3", "--sde-tail", "0.4",
                                  "--sde-init", "ready", "--sde-start", "5", "--lam", "2"])
    assert cfg.sde == SDEConfig(sigma=0.25, horizon=7, samples=3, tail=0.4, start="ready")
    assert cfg.sde_start == 5 and cfg.lam == 2.0
    assert cli.from_dict(TrainConfig, dataclasses.asdict(cfg)) == cfg
    with pytest.raises(ValueError, match="no field"):
        cli.from_dict(TrainConfig, {"nope": 1})


def test_degrees_negative_numbers_and_booleans():
    """--yaw takes degrees into radians, a negative first number parses, and --no-X / --X set booleans."""
    cfg = cli.parse(EvalConfig, ["--yaw", "-30", "--center", "-0.1,0.2,0.5", "--no-plots", "--closed-loop"])
    assert cfg.yaw == pytest.approx(math.radians(-30)) and cfg.center == (-0.1, 0.2, 0.5)
    assert not cfg.plots and cfg.closed_loop
    d = cli.parse(DataConfig, ["--y", "-0.2,0.2", "--x=0.3,0.5"])
    assert d.workspace.y == (-0.2, 0.2) and d.workspace.x == (0.3, 0.5)


@pytest.mark.parametrize("module", ["bcjax.train", "bcjax.data", "bcjax.eval", "bcjax.bench", "bcjax.draw", "bcjax.view"])
def test_help_in_a_process(module):
    """`python -m MODULE --help` exits 0 and gives each option a meaning (train: a unit in brackets)."""
    r = subprocess.run([sys.executable, "-m", module, "--help"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "usage: python -m " + module in r.stdout
    if module == "bcjax.train":
        flat = " ".join(r.stdout.split())
        assert "--task-weight" in flat and "[rad^2 / m^2]" in flat and "--sigma" in flat
