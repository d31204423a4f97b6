"""The CLI's config commands, in-process through main() and once through the console script."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from antisway.cli import main
from antisway.config import Config, config_reference, load_config

CONFIG_DIR = Path(__file__).parents[2] / "config"


@pytest.fixture
def bad_file(tmp_path: Path) -> Path:
    path = tmp_path / "bad.yaml"
    path.write_text("plant:\n  ms: 0.3\ncontroller:\n  horizon: 0\n")
    return path


def test_check_good_file(capsys):
    path = CONFIG_DIR / "hanging.yaml"
    assert main(["config", "check", str(path)]) == 0
    assert capsys.readouterr().out == f"ok: {path}\n"


def test_check_bad_file_exits_2_with_every_error_and_no_traceback(capsys, bad_file):
    assert main(["config", "check", str(bad_file)]) == 2
    out, err = capsys.readouterr()
    assert out == ""
    assert err.splitlines() == [
        f"{bad_file}: plant.ms: unknown key (did you mean 'm_s'?)",
        f"{bad_file}: controller.horizon = 0: must be >= 1",
    ]


def test_check_applies_set(capsys, bad_file):
    assert main(["config", "check", str(CONFIG_DIR / "default.yaml"), "--set", "plant.l=-1"]) == 2
    assert capsys.readouterr().err.startswith("--set: plant.l = -1.0: ")
    assert main(["config", "check", str(bad_file), "--set", "controller.horizon=30"]) == 2
    assert "horizon" not in capsys.readouterr().err


def test_show_prints_yaml_that_loads_back_equal(capsys, tmp_path):
    overrides = [
        "--set",
        "controller.horizon=32",
        "--set",
        "sim.impulses=[{t: 1, impulse: [1,0,0]}]",
    ]
    hanging = CONFIG_DIR / "hanging.yaml"
    assert main(["config", "show", str(hanging), *overrides]) == 0
    (tmp_path / "shown.yaml").write_text(capsys.readouterr().out)
    shown = load_config(tmp_path / "shown.yaml")
    assert shown == load_config(hanging, [overrides[1], overrides[3]])
    assert shown.controller.horizon == 32


def test_show_without_a_file_prints_the_defaults(capsys, tmp_path):
    assert main(["config", "show"]) == 0
    (tmp_path / "shown.yaml").write_text(capsys.readouterr().out)
    assert load_config(tmp_path / "shown.yaml") == Config()


def test_keys_prints_a_markdown_row_per_key(capsys):
    assert main(["config", "keys"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[:2] == ["| key | default | meaning |", "|---|---|---|"]
    assert [line.split(" | ")[0] for line in lines[2:]] == [
        f"| `{key}`" for key, *_ in config_reference()
    ]
    assert all(line.count(" | ") == 2 for line in lines[2:])  # "|" inside a meaning is escaped


def test_a_node_command_rejects_a_bad_config_before_starting(capsys, bad_file):
    assert main(["sim", "--config", str(bad_file)]) == 2
    assert "controller.horizon = 0" in capsys.readouterr().err
    assert main(["target", "1", "0", "0.5", "--set", "bus.rig"]) == 2
    assert capsys.readouterr().err.startswith("--set 'bus.rig': expected KEY.PATH=VALUE")


def test_usage_errors_exit_2(capsys):
    with pytest.raises(SystemExit) as info:
        main(["config", "check"])
    assert info.value.code == 2
    assert "FILE" in capsys.readouterr().err


def test_installed_console_script(bad_file):
    script = Path(sys.executable).with_name("antisway")
    result = subprocess.run(
        [script, "config", "check", str(bad_file)], capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 2
    assert f"{bad_file}: controller.horizon = 0" in result.stderr
    assert "Traceback" not in result.stderr


def test_a_controller_its_weights_cannot_build_exits_2_at_once_with_why():
    """Weights within their bounds whose MPC cannot be built (the constraints' rows lose
    their block pattern): the daemon says so naming the key and exits 2. It used to hang
    after the message, its Zenoh session left open (and weights past the DARE's reach
    escaped as a traceback)."""
    script = Path(sys.executable).with_name("antisway")
    result = subprocess.run(
        [script, "controller", "--config", str(CONFIG_DIR / "default.yaml"),
         "--set", "controller.weights.force_rate=1e9"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert result.returncode == 2, result.stderr
    assert "bad configuration: controller.weights" in result.stderr
    assert "Traceback" not in result.stderr
