"""bcjax's public names: every one resolves, and the type checkers see the same set as the run time."""

import ast
import importlib
from pathlib import Path

import bcjax

INIT = Path(bcjax.__file__)


def _type_checking_names() -> dict[str, str]:
    """name -> module of the imports under ``if TYPE_CHECKING:`` in bcjax/__init__.py."""
    out = {}
    for node in ast.parse(INIT.read_text()).body:
        if isinstance(node, ast.If) and getattr(node.test, "id", None) == "TYPE_CHECKING":
            for imp in node.body:
                assert isinstance(imp, ast.ImportFrom), ast.dump(imp)
                out.update({a.asname or a.name: imp.module for a in imp.names})
    return out


def test_all_names_resolve_to_their_modules():
    """Each name of bcjax.__all__ is an attribute, and a lazy one is the object its module defines."""
    for name in bcjax.__all__:
        value = getattr(bcjax, name)
        mod = bcjax._LAZY.get(name)
        if mod is not None:
            assert value is getattr(importlib.import_module(mod), name), name


def test_type_checkers_see_the_lazy_names():
    """The TYPE_CHECKING imports are exactly the lazy names, from the same modules (so mypy and IDEs see real types)."""
    assert _type_checking_names() == bcjax._LAZY


def test_all_is_the_lazy_names_and_the_eager_ones():
    """__all__ lists every lazy name, the root error and the version, and nothing else."""
    assert sorted(bcjax.__all__) == sorted({*bcjax._LAZY, "BcjaxError", "__version__"})


def test_unknown_name_is_an_attribute_error():
    """A name bcjax does not have raises AttributeError naming it."""
    try:
        bcjax.no_such_name  # noqa: B018
    except AttributeError as e:
        assert "no_such_name" in str(e)
    else:
        raise AssertionError("bcjax.no_such_name did not raise")
