"""bcjax._util.cli: flags generated from the config dataclasses, with help from their documentation."""

import bcjax  # noqa: I001  (first: sets XLA_FLAGS before jax starts)

import dataclasses
import logging
import math
import re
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
from bcjax.view.config import ViewConfig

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
    cfg = cli.parse(
        TrainConfig,
        [
            "--sigma",
            "0.25",
            "--horizon",
            "7",
            "--sde-samples",
            "3",
            "--sde-tail",
            "0.4",
            "--sde-init",
            "ready",
            "--sde-start",
            "5",
            "--lam",
            "2",
        ],
    )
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


@pytest.mark.parametrize(
    "module", ["bcjax.train", "bcjax.data", "bcjax.eval", "bcjax.bench", "bcjax.draw", "bcjax.view"]
)
def test_help_in_a_process(module):
    """`python -m MODULE --help` exits 0, gives each option a meaning (train: a unit in brackets) and offers
    --quiet and --verbose."""
    r = subprocess.run(
        [sys.executable, "-m", module, "--help"], capture_output=True, text=True, check=False, timeout=120
    )
    assert r.returncode == 0, r.stderr
    assert "usage: python -m " + module in r.stdout
    assert "--quiet" in r.stdout and "--verbose" in r.stdout
    if module == "bcjax.train":
        flat = " ".join(r.stdout.split())
        assert "--task-weight" in flat and "[rad^2 / m^2]" in flat and "--sigma" in flat


COMMANDS = ["bcjax.train", "bcjax.data", "bcjax.eval", "bcjax.bench", "bcjax.draw", "bcjax.view"]
#: Runs a command's --help as ``python -m`` does and prints whether JAX was imported.
HELP_PROBE = """
import runpy, sys
sys.argv = ["{module}", "--help"]
try:
    runpy.run_module("{module}", run_name="__main__", alter_sys=True)
except SystemExit as e:
    assert e.code in (0, None), e.code
print("JAX" if "jax" in sys.modules else "NO-JAX", file=sys.stderr)
"""


@pytest.mark.parametrize("module", COMMANDS)
def test_help_imports_no_jax(module):
    """`python -m MODULE --help` answers from the options alone: JAX is never imported (so it takes well under
    a second, where importing JAX takes seconds)."""
    r = subprocess.run(
        [sys.executable, "-c", HELP_PROBE.format(module=module)],
        capture_output=True,
        text=True,
        check=False,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    assert "usage:" in r.stdout
    assert r.stderr.strip().splitlines()[-1] == "NO-JAX"


def test_importing_bcjax_configures_no_logging():
    """Importing the library (its packages, the training loop, the builder) installs no log handler and sets
    no level: only a command's parse does."""
    code = (
        "import logging, bcjax, bcjax.train.loop, bcjax.data.builder, bcjax.data.audit, bcjax.bench.report; "
        "print(logging.getLogger().handlers, logging.getLogger('bcjax').handlers, "
        "logging.getLogger('bcjax').level)"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False, timeout=300)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["[]", "[]", "0"]


@pytest.mark.parametrize(
    "flag, shown",
    [
        ([], ["info", "warning"]),
        (["--quiet"], ["warning"]),
        (["-q"], ["warning"]),
        (["--verbose"], ["debug", "info", "warning"]),
    ],
)
def test_quiet_and_verbose_set_what_is_logged(flag, shown, capsys):
    """--quiet shows warnings and errors only, the default adds INFO, --verbose DEBUG; each record is one line
    named after the command (``bcjax.train: warning: ...``), whichever module logged it."""
    cli.parse(TrainConfig, flag, prog="python -m bcjax.train")
    cli.parse(TrainConfig, flag, prog="python -m bcjax.train")  # a second parse replaces the handler
    log = logging.getLogger("bcjax.data.audit")
    capsys.readouterr()
    log.debug("a debug line")
    log.info("data: a note")
    log.warning("a warning\nsplit over lines")
    other = logging.getLogger("otherlib")
    other.info("not shown")
    other.warning("shown")
    logging.info("root: not shown, and no basicConfig")  # noqa: LOG015  (as mujoco.mjx does)
    err = capsys.readouterr().err.splitlines()
    want = {
        "debug": "bcjax.train: debug: a debug line",
        "info": "bcjax.train: data: a note",
        "warning": "bcjax.train: warning: a warning split over lines",
    }
    assert err == [want[k] for k in ("debug", "info", "warning") if k in shown] + ["otherlib: warning: shown"]


def test_progress_bar_only_on_a_terminal(capsys):
    """A progress bar is drawn on a terminal only (a pipe or a log file gets none), and never under --quiet."""

    class Tty:
        def isatty(self):
            return True

    cli.configure_logging(logging.INFO)
    assert cli.progress_bar_wanted(Tty()) and not cli.progress_bar_wanted(sys.stderr)  # pytest captures stderr
    cli.configure_logging(logging.WARNING)
    assert not cli.progress_bar_wanted(Tty())
    cli.configure_logging(logging.INFO)


def _option_helps(cls):
    for action in cli.build_parser(cls, "prog")._actions:
        if action.help and action.option_strings:
            yield action.option_strings[0], action.help


@pytest.mark.parametrize("cls", CONFIGS, ids=lambda c: c.__name__)
def test_help_states_each_default_once(cls):
    """No option's help says its default twice: where the documentation states it, no "(default: X)" is added."""
    for flag, text in _option_helps(cls):
        assert not re.search(r"(\(default\b|\bdefault: ).*\(default: [^()]*\)$", text, re.DOTALL), (flag, text)
    helps = dict(_option_helps(EvalConfig))
    assert helps["--points"].endswith("(default: as many as the file holds).")
    assert helps["--size"].endswith("(default: 0.15)")


def test_one_flag_for_the_ik_tolerance(capsys):
    """The IK tolerance [m] is --tol in data, eval and bench; bench's old --tol-m still works, unlisted, and its
    errors name --tol."""
    for cls in (DataConfig, EvalConfig, BenchConfig):
        text = cli.build_parser(cls, "prog").format_help()
        assert re.search(r"--tol TOL\b", text) and "--tol-m" not in text, cls
    assert cli.parse(BenchConfig, ["ik", "--tol", "2e-4"]).tol_m == 2e-4
    assert cli.parse(BenchConfig, ["ik", "--tol-m", "3e-4"]).tol_m == 3e-4
    with pytest.raises(SystemExit) as e:
        cli.parse(BenchConfig, ["ik", "--tol-m", "0"], prog="python -m bcjax.bench")
    assert e.value.code == 1
    assert "error: --tol must be > 0, got 0.0" in capsys.readouterr().err


@pytest.mark.parametrize(
    "cls, argv, msg",
    [
        (TrainConfig, ["--sde-start", "-1"], "error: --sde-start must be >= 0, got -1"),
        (TrainConfig, ["--task-weight", "-1"], "error: --task-weight, --lam and --sde-smooth must be >= 0"),
        (TrainConfig, ["--epochs", "0"], "error: --epochs and --log-every must be positive"),
        (TrainConfig, ["--sde-init", "ready", "--sde-tail", "2"], "error: --sde-tail must be in (0, 1]"),
        (TrainConfig, ["--sde-smooth", "1"], "it needs --lam > 0"),
        (DataConfig, ["--continuity-dist", "0"], "error: --continuity-dist must be a finite number > 0"),
        (EvalConfig, ["--render-size", "8,8"], "error: --render-size must be W,H in 16..4096 pixels"),
    ],
)
def test_config_errors_name_the_flag(cls, argv, msg, capsys):
    """A config's validation error, raised through the command line, names the flag (--sde-start), not the
    field (sde_start), nested configs' flags included; exit status 1, one line."""
    with pytest.raises(SystemExit) as e:
        cli.parse(cls, argv, prog="python -m bcjax.x")
    err = capsys.readouterr().err.strip().splitlines()
    assert e.value.code == 1 and len(err) == 1 and msg in err[0], err
    assert not re.search(r"(?<![-\w])[a-z]+_[a-z_]+ must", err[0]), err


def test_name_flags_leaves_prose_alone():
    """name_flags turns field names into flags in the subject, in snake_case and in comparisons only."""
    flags = {"out": "out", "lam": "lam", "sde_smooth": "sde-smooth", "data": "data", "--tol-m": "tol"}
    assert cli.name_flags("out must be new; the data stays", flags) == "--out must be new; the data stays"
    assert cli.name_flags("sde_smooth needs lam > 0 and --tol-m", flags) == "--sde-smooth needs --lam > 0 and --tol"
    assert cli.name_flags("the data 'out' is bad", flags) == "the data 'out' is bad"


def test_train_hint_checkout_or_installed(tmp_path, monkeypatch):
    """A checkout (Makefile beside the package) is told `make train`; an installed bcjax (bcjax/_assets, or no
    Makefile) the python -m pair; load_policy's missing-checkpoint error says the one that applies."""
    pkg = tmp_path / "repo" / "bcjax"
    pkg.mkdir(parents=True)
    assert cli.train_hint(pkg) == cli.TRAIN_INSTALLED
    (tmp_path / "repo" / "Makefile").write_text("train:\n")
    assert cli.train_hint(pkg) == "make train"
    (pkg / "_assets").mkdir()
    assert cli.train_hint(pkg) == cli.TRAIN_INSTALLED
    assert "python -m bcjax.data --out data/default.npz && python -m bcjax.train" in cli.TRAIN_INSTALLED
    real = cli.train_hint
    monkeypatch.setattr(cli, "train_hint", lambda: real(pkg))
    with pytest.raises(bcjax.CheckpointError) as e:
        bcjax.load_policy(tmp_path / "nope")
    assert cli.TRAIN_INSTALLED in str(e.value) and "make train" not in str(e.value)


def test_data_help_names_the_inspect_subcommand(capsys):
    """`python -m bcjax.data --help` gives both forms: the build flags and `inspect FILE`."""
    import bcjax.data.cli

    with pytest.raises(SystemExit):
        bcjax.data.cli.parse_args(["--help"])
    out = capsys.readouterr().out
    assert out.startswith("usage: python -m bcjax.data [build flags]\n")
    assert "python -m bcjax.data inspect FILE" in out.split("\n\n")[0]
