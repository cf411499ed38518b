"""The README's promises: its two commands, and the demo table it quotes (a stale table is a
wrong claim, so the test reruns the demo and compares)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from clusterspace.sim.runner import demo_table, simulate

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()


def test_readme_opens_with_the_two_commands_and_ci_runs_the_second():
    block = re.search(r"```bash\n(.*?)```", README, re.S)
    assert block and README.index(block.group(0)) < README.index("## ")
    lines = [ln.split("#")[0].strip() for ln in block.group(1).strip().splitlines()]
    assert lines == ["bash scripts/demo", "bash scripts/test"]
    assert "bash scripts/test" in (ROOT / ".ci" / "run").read_text()


def test_readme_demo_table_is_what_the_demo_prints():
    _, raw, _ = simulate("paper-fig7")
    _, tuned, _ = simulate("paper-fig7-tuned")
    table = demo_table(raw, tuned)
    blocks = re.findall(r"^```\w*\n(.*?)^```", README, re.S | re.M)
    quoted = next(b for b in blocks if "sensed (raw fixes)" in b)
    # the README quotes the table without its three-line caption
    ours = [ln.rstrip() for ln in table.splitlines()[3:]]
    assert quoted.rstrip("\n").splitlines() == ours, (
        "README's demo table is stale: paste the table `clusterspace demo` prints"
    )


PYTHON_BLOCKS = re.findall(r"^```python\n(.*?)^```", README, re.S | re.M)


@pytest.mark.parametrize("k", range(len(PYTHON_BLOCKS)))
def test_every_python_block_in_the_readme_runs(k, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # blocks that write results write them here
    ns: dict = {"__name__": f"readme_block_{k}"}
    try:
        exec(compile(PYTHON_BLOCKS[k], f"README.md python block {k}", "exec"), ns)
    finally:
        server = ns.get("server")
        if server is not None and hasattr(server, "stop_thread"):
            server.stop_thread()
