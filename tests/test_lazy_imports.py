"""The package and the ``defog`` parser import no heavy dependency; every public name resolves."""
import subprocess
import sys

import pytest


def test_defog_parser_imports_no_torch():
    code = ("import sys\nfrom torchrl_defog.cli import build_parser\nbuild_parser()\n"
            "heavy = [m for m in ('torch', 'torchrl', 'tensordict', 'gymnasium', 'minari',"
            " 'matplotlib') if m in sys.modules]\nprint(heavy)\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]"


@pytest.mark.parametrize("package", ["torchrl_defog", "torchrl_defog.trainers",
                                     "torchrl_defog.eval", "torchrl_defog.datasets"])
def test_every_exported_name_resolves(package):
    import importlib

    mod = importlib.import_module(package)
    for name in mod.__all__:
        assert getattr(mod, name) is not None, name
        assert name in dir(mod)
    with pytest.raises(AttributeError, match=f"{package!r} has no attribute 'no_such_name'"):
        getattr(mod, "no_such_name")
