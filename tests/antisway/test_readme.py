"""The docs stay true: the config table (docs/configuration.md) is the schema's, and the
plain-Zenoh example (docs/topics.md) works."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from antisway.config import config_keys_markdown

DOCS = Path(__file__).resolve().parents[2] / "docs"
CONFIGURATION = DOCS / "configuration.md"
TOPICS = DOCS / "topics.md"


def _between(text: str, name: str) -> str:
    match = re.search(rf"<!-- {name}:start -->\n(.*?)<!-- {name}:end -->", text, re.S)
    assert match, f"docs/configuration.md has no {name} markers"
    return match.group(1)


def test_config_table_is_generated_from_the_schema():
    assert _between(CONFIGURATION.read_text(), "config-keys") == config_keys_markdown(), (
        "docs/configuration.md's config table is stale: regenerate it with `antisway config keys`"
    )


@pytest.mark.slow
def test_plain_zenoh_example_receives_states_from_a_running_sim(write_config, spawn, rig, endpoint):
    text = TOPICS.read_text()
    block = re.search(r"#+ From plain Python.*?```python\n(.*?)```", text, re.S)
    assert block, "docs/topics.md lost its plain-Python example"
    code = block.group(1)
    assert "antisway" not in code.replace("antisway/demo/", "")  # zenoh only
    code = code.replace("tcp/127.0.0.1:7447", endpoint).replace(
        "antisway/demo/", f"antisway/{rig}/"
    )
    sim = spawn(["sim", "--config", write_config(sim={"mode": "realtime"})])
    sim.wait_for_output("sim", timeout=30)
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 0, result.stderr
    lines = result.stdout.strip().splitlines()
    assert len(lines) == 10
    seqs = [int(line.split()[0]) for line in lines]
    assert seqs == sorted(seqs) and len(set(seqs)) == 10
