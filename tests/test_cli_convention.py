"""One command-line convention (propanom_sim.cli): one parser, exit 2 for usage errors and 1 for
bad input, one readable line on stderr, every ``main`` returns an int; one errors module per
package."""

from __future__ import annotations

import ast
import tomllib
from pathlib import Path

import pytest

from propanom_sim import cli
from propanom_sim.errors import UsageError

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src"


def scripts() -> dict[str, str]:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    return project["scripts"]


@pytest.mark.parametrize("name", sorted(scripts()))
def test_every_main_returns_an_int(name):
    module, function = scripts()[name].split(":")
    path = SRC / (module.replace(".", "/") + ".py")
    tree = ast.parse(path.read_text())
    (main,) = [n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name == function]
    assert main.returns is not None and ast.unparse(main.returns) == "int", name
    returns = [r for r in ast.walk(main) if isinstance(r, ast.Return)]
    assert returns and all(r.value is not None for r in returns), name


def test_one_parser_class():
    found = []
    for path in sorted(SRC.rglob("*.py")):
        where = str(path.relative_to(SRC))
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ClassDef) and any(
                ast.unparse(b).endswith("ArgumentParser") for b in node.bases
            ):
                found.append(f"{where}: class {node.name}")
            if isinstance(node, ast.Call) and ast.unparse(node.func) == "argparse.ArgumentParser":
                found.append(f"{where} line {node.lineno}: argparse.ArgumentParser()")
    assert found == ["propanom_sim/cli.py: class Parser"], found


def test_no_flag_names_in_library_errors():
    """The training library says which setting is wrong, not which flag (the CLI's word)."""
    tree = ast.parse((SRC / "propanom_classify" / "training" / "train.py").read_text())
    bad = [
        f"line {node.lineno}"
        for node in ast.walk(tree)
        if isinstance(node, ast.Raise)
        and node.exc is not None
        and "TrainingError" in ast.unparse(node.exc)
        and '"--' in ast.unparse(node.exc)
    ]
    assert not bad, bad


def _run(body, capsys):
    code = cli.run_main("propanom-x", body)
    return code, capsys.readouterr().err


def _raise(exc):
    def body():
        raise exc

    return body


def test_run_main_exit_statuses_and_one_line(capsys, tmp_path):
    assert _run(lambda: 0, capsys) == (0, "")
    assert _run(lambda: None, capsys) == (0, "")
    assert _run(lambda: 3, capsys) == (3, "")
    code, err = _run(_raise(UsageError("--n must be >= 1, got 0")), capsys)
    assert (
        code == cli.USAGE == 2
        and err == "propanom-x: error: --n must be >= 1, got 0 (see --help)\n"
    )
    code, err = _run(_raise(ValueError("data.npz: not a sweep")), capsys)
    assert code == cli.BAD_INPUT == 1 and err == "propanom-x: error: data.npz: not a sweep\n"

    def missing():
        open(tmp_path / "none.json")

    code, err = _run(missing, capsys)
    assert (
        code == 1
        and err == f"propanom-x: error: {tmp_path / 'none.json'}: No such file or directory\n"
    )
    code, err = _run(_raise(KeyboardInterrupt()), capsys)
    assert code == 130 and err == "propanom-x: interrupted\n"
    with pytest.raises(ZeroDivisionError):  # a bug is not bad input: its traceback is kept
        cli.run_main("propanom-x", lambda: 1 // 0)


def test_a_bad_command_line_is_one_line_and_exit_2(capsys):
    parser = cli.Parser(prog="propanom-x")
    parser.add_argument("--n", type=int, required=True)
    with pytest.raises(SystemExit) as exc:
        parser.parse_args(["--n", "x"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("propanom-x: error: argument --n")


def test_one_errors_module_per_package_and_the_old_names_kept():
    from propanom_classify import errors as classify_errors
    from propanom_classify import modelfile
    from propanom_detect import errors as detect_errors
    from propanom_detect import stream
    from propanom_sim import errors
    from propanom_sim.bag import bags, channel_map
    from propanom_sim.batch import parallel
    from propanom_sim.data import dataset
    from propanom_sim.ros import replay

    assert bags.BagError is errors.BagError and channel_map.MapError is errors.MapError
    assert replay.ReplayError is errors.ReplayError and dataset.DatasetError is errors.DatasetError
    assert parallel.SchedulerError is errors.SchedulerError
    assert stream.StreamClosedError is detect_errors.StreamClosedError
    assert modelfile.ModelFileError is classify_errors.ModelFileError
    for module in (errors, detect_errors, classify_errors):
        own = [v for v in vars(module).values() if getattr(v, "__module__", "") == module.__name__]
        assert own and all(isinstance(c, type) and issubclass(c, Exception) for c in own)


def test_error_classes_live_in_the_errors_modules():
    elsewhere = []
    for path in sorted(SRC.rglob("*.py")):
        where = str(path.relative_to(SRC))
        if path.name == "errors.py" or where.startswith("propanom_console"):
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if (
                isinstance(node, ast.ClassDef)
                and not node.name.startswith("_")  # control flow that never leaves its module
                and any(ast.unparse(b).endswith(("Error", "Exception")) for b in node.bases)
            ):
                elsewhere.append(f"{where}: {node.name}")
    assert not elsewhere, elsewhere
