"""The command line never destroys user files and answers user errors in one line.

Each command that writes a results folder is driven with each bad destination; each must exit
2 with one line naming the flag or file, and leave every existing file as it was and nothing
new beside it.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from clusterspace.cli import main
from clusterspace.results.folder import (
    MARKER,
    OutputError,
    commit_output,
    prepare_output,
    results_folder,
)
from clusterspace.scenario.schema import ScenarioError, load_scenario
from plot_checks import assert_real_picture
from signals_helpers import python_sigint_handler, sigint_default

SRC = str(Path(__file__).resolve().parents[1] / "src")
ROS2_SCENARIO = str(Path(__file__).resolve().parent / "data" / "ros2-triangle.toml")

# Fast variants of each writing command (the output checks run before any long computation).
COMMANDS = {
    "run": ["run", "paper-fig6", "-q"],
    "demo": ["demo", "-q"],
    "analyze": ["analyze", "triangle3", "--samples", "2", "--x", "p:5:10:2", "--y",
                "q:5:10:2"],
    "control": ["control", ROS2_SCENARIO, "--no-stdin", "--wait", "1"],
    "pilot": ["pilot", "--port", "0"],
}
#: Commands that always write a new folder (no --force): demo replaces only its own earlier
#: folder, the pilot station's live audit trail never replaces anything.
NO_FORCE = {"demo", "pilot"}


def cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=SRC)
    return subprocess.run([sys.executable, "-m", "clusterspace", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=300)


@pytest.fixture
def cli_here(monkeypatch, capfd):
    """``clusterspace ARGS`` run by :func:`clusterspace.cli.main` inside this process.

    For checks of what a command decides (refusals, messages, files left alone), which the
    same code makes in a process of its own; the tests of process behaviour (exit status,
    interrupts, no traceback) start real processes with :func:`cli`. An exception escaping
    ``main`` (what a process would print as a traceback) fails the test.
    """

    def run(*args: str, cwd: Path) -> subprocess.CompletedProcess:
        monkeypatch.chdir(cwd)
        capfd.readouterr()  # only this command's output
        try:
            code = main(list(args))
        except SystemExit as exc:  # argparse's usage errors
            code = exc.code if isinstance(exc.code, int) else 1
        out, err = capfd.readouterr()
        return subprocess.CompletedProcess(["clusterspace", *args], code, out, err)

    return run


def snapshot(root: Path) -> dict[str, bytes | None]:
    return {str(p.relative_to(root)): (p.read_bytes() if p.is_file() else None)
            for p in sorted(root.rglob("*"))}


def user_files(root: Path) -> None:
    (root / "mydata").mkdir()
    (root / "mydata" / "thesis.tex").write_text("draft\n")
    (root / "notes.txt").write_text("my notes\n")
    (root / "empty.txt").write_text("")


BAD_OUT = [
    ("mydata", "folder clusterspace did not make"),
    ("notes.txt", "is a file"),
    ("empty.txt", "is a file"),
    ("notes.txt/sub", "'notes.txt' is a file"),
    (".", "working directory"),
    ("/proc/clusterspace-x", "cannot create it"),
]


CASES = [(c, f) for c in sorted(COMMANDS) for f in (False, True) if not (c in NO_FORCE and f)]


def assert_refused_in_one_line(res: subprocess.CompletedProcess, command: str,
                               reason: str) -> None:
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, res.stderr
    assert lines[0].startswith(f"clusterspace {command}: error: --out ")
    assert reason in lines[0]
    assert "Traceback" not in res.stderr


@pytest.mark.parametrize(("command", "force"), CASES)
@pytest.mark.parametrize(("out", "reason"), BAD_OUT)
def test_a_bad_destination_is_refused_in_one_line_and_nothing_changes(
        tmp_path, cli_here, command, force, out, reason):
    user_files(tmp_path)
    before = snapshot(tmp_path)
    args = [*COMMANDS[command], "--out", out] + (["--force"] if force else [])
    res = cli_here(*args, cwd=tmp_path)
    assert_refused_in_one_line(res, command, reason)
    assert snapshot(tmp_path) == before


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_a_command_process_refusing_its_destination_exits_2_in_one_line(tmp_path, command):
    # The same refusals as above, by the real command line: exit status 2, one line on
    # stderr, no traceback, nothing changed.
    user_files(tmp_path)
    before = snapshot(tmp_path)
    res = cli(*COMMANDS[command], "--out", "notes.txt/sub", cwd=tmp_path)
    assert_refused_in_one_line(res, command, "'notes.txt' is a file")
    assert snapshot(tmp_path) == before




def test_force_replaces_only_an_earlier_result(tmp_path, cli_here):
    res = cli_here("run", "paper-fig6", "-q", "--out", "res", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    assert (tmp_path / "res" / MARKER).is_file()
    again = cli_here("run", "paper-fig6", "-q", "--out", "res", cwd=tmp_path)
    assert again.returncode == 2 and "pass --force" in again.stderr
    (tmp_path / "res" / "metrics.json").write_text("stale")
    forced = cli_here("run", "paper-fig6", "-q", "--out", "res", "--force", cwd=tmp_path)
    assert forced.returncode == 0, forced.stderr
    assert (tmp_path / "res" / "metrics.json").read_text() != "stale"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["res"]  # nothing left beside it


def test_demo_replaces_its_own_folder(tmp_path):
    tmp = prepare_output(tmp_path / "out" / "demo", force=True)
    (tmp / "old.txt").write_text("earlier demo")
    commit_output(tmp, tmp_path / "out" / "demo")
    res = cli("demo", "-q", "--out", "out/demo", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    names = sorted(p.name for p in (tmp_path / "out" / "demo").iterdir())
    assert "old.txt" not in names and "table.txt" in names
    for picture in ("history.png", "paper-fig7/overhead.png", "paper-fig7-tuned/history.png"):
        assert_real_picture(tmp_path / "out" / "demo" / picture)
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["demo"]


def test_the_home_directory_and_root_are_refused(tmp_path, monkeypatch):
    monkeypatch.setenv("HOME", str(tmp_path))
    (tmp_path / MARKER).write_text("{}")  # even one that looks like a results folder
    for where, why in ((tmp_path, "home directory"), (Path("/"), "file-system root")):
        with pytest.raises(OutputError, match=why):
            prepare_output(where, force=True)


def test_a_failed_write_leaves_nothing_behind(tmp_path):
    (tmp_path / "res").mkdir()  # an empty folder is accepted and kept on failure
    with pytest.raises(RuntimeError), results_folder(tmp_path / "res", force=False) as tmp:
        (tmp / "half.csv").write_text("1,2")
        raise RuntimeError("disk full")
    assert [p.name for p in tmp_path.iterdir()] == ["res"]
    assert list((tmp_path / "res").iterdir()) == []


def test_ctrl_c_while_the_folder_is_being_made_leaves_nothing(tmp_path, monkeypatch):
    # The window the test below can hit on a loaded machine: the temporary folder exists
    # (what it waits for) but its marker is not written yet.
    import clusterspace.results.folder as folder

    def interrupted(tmp, tool):
        (Path(tmp) / "half").write_text("")
        raise KeyboardInterrupt

    monkeypatch.setattr(folder, "_write_marker", interrupted)
    with pytest.raises(KeyboardInterrupt):
        prepare_output(tmp_path / "res", force=False)
    assert list(tmp_path.iterdir()) == []
    folder.discard_unfinished()  # nothing of it is left registered either
    assert list(tmp_path.iterdir()) == []


def test_an_interrupted_run_leaves_nothing(tmp_path):
    env = dict(os.environ, PYTHONPATH=SRC)
    scen = tmp_path.parent / f"{tmp_path.name}-long.toml"  # outside the folder checked below
    text = (Path(SRC) / "clusterspace" / "scenario" / "scenarios" / "paper-fig7.toml").read_text()
    scen.write_text(text.replace("duration = 105.0", "duration = 5000.0"))
    proc = subprocess.Popen([sys.executable, "-m", "clusterspace", "run", str(scen),
                             "--out", "res"], cwd=tmp_path, env=env, stderr=subprocess.PIPE,
                            text=True, preexec_fn=sigint_default)
    # wait until the run has started writing (its hidden temporary folder exists)
    deadline = time.monotonic() + 120
    while not any(p.name.startswith(".res.partial-") for p in tmp_path.iterdir()):
        assert proc.poll() is None and time.monotonic() < deadline
        time.sleep(0.05)
    proc.send_signal(2)  # Ctrl-C
    err = proc.communicate(timeout=60)[1]
    # Interrupted either way: 130 from the command line, or death by SIGINT, which Python
    # chooses at exit when the interrupt landed inside code a C extension evaluated (its
    # "unhandled KeyboardInterrupt" flag is set even though clusterspace handled it).
    assert proc.returncode in (130, -2), err
    assert "interrupted" in err.splitlines()[-1], err
    assert list(tmp_path.iterdir()) == []


# A command stuck in compiled code that releases the GIL and never returns to Python, where
# Ctrl-C would act: what numba's LLVM passes are while a first run compiles its kernels.
STUCK_COMMAND = """
import sys
from numba import njit
from clusterspace.cli import interrupt_watchdog
from clusterspace.results.folder import prepare_output

@njit(cache=False, nogil=True)
def spin(n):
    x = 0.0
    for i in range(n):
        x = (x + i) % 7.0
    return x

spin(10)  # compiled before the interrupt can land
with interrupt_watchdog(grace=float(sys.argv[1])):
    prepare_output("res", force=False)
    announced = False
    while True:
        try:
            if not announced:
                announced = True
                print("stuck", flush=True)
            spin(10**15)
        except KeyboardInterrupt:  # landed before spin began: be stuck all the same
            pass
"""


@pytest.mark.parametrize(("grace", "presses"), [(3.0, 1), (3600.0, 2)])
def test_ctrl_c_ends_a_command_stuck_in_compiled_code(tmp_path, grace, presses):
    # One Ctrl-C ends it once the grace time has passed; a second one at once. Either way the
    # results folder it was writing is gone.
    proc = subprocess.Popen([sys.executable, "-c", STUCK_COMMAND, str(grace)], cwd=tmp_path,
                            env=dict(os.environ, PYTHONPATH=SRC), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, preexec_fn=sigint_default)
    try:
        assert proc.stdout.readline() == "stuck\n", proc.communicate(timeout=60)
        assert any(p.name.startswith(".res.partial-") for p in tmp_path.iterdir())
        for _ in range(presses):
            proc.send_signal(2)
            time.sleep(0.5)  # two separate presses, not one
        err = proc.communicate(timeout=120)[1]
    finally:
        proc.kill()  # a failed check must not leave it spinning
        proc.communicate()
    assert proc.returncode == 130, err
    assert f"interrupted (not ended {grace:g} s after Ctrl-C" in err.splitlines()[-1], err
    assert list(tmp_path.iterdir()) == []


# A command that handles Ctrl-C itself (as `control` does: stop, then write the results).
OWN_HANDLER_COMMAND = """
import signal, time
from clusterspace.cli import interrupt_watchdog

seen = []
with interrupt_watchdog(grace=0.5):
    signal.signal(signal.SIGINT, lambda *_: seen.append(time.monotonic()))
    print("ready", flush=True)
    while not seen or time.monotonic() - seen[0] < 3.0:  # a long clean-up after Ctrl-C
        time.sleep(0.01)
print("finished", flush=True)
"""


def test_a_command_that_handles_ctrl_c_itself_is_not_cut_short(tmp_path):
    proc = subprocess.Popen([sys.executable, "-c", OWN_HANDLER_COMMAND], cwd=tmp_path,
                            env=dict(os.environ, PYTHONPATH=SRC), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, preexec_fn=sigint_default)
    try:
        assert proc.stdout.readline() == "ready\n", proc.communicate(timeout=60)
        proc.send_signal(2)
        out, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
        proc.communicate()
    assert proc.returncode == 0 and out == "finished\n", err


def test_a_bundled_name_is_not_hidden_by_a_local_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "paper-fig7").mkdir()
    (tmp_path / "paper-fig7" / "metrics.json").write_text("{}")
    assert load_scenario("paper-fig7").source == "paper-fig7"
    with pytest.raises(ScenarioError, match="is a directory"):
        load_scenario("./paper-fig7")
    with pytest.raises(ScenarioError, match=r"bundled: .*paper-fig6"):
        load_scenario("paper-fig99")
    (tmp_path / "mine.toml").write_bytes(b"\xd0\xcf\x11\xe0 binary")
    with pytest.raises(ScenarioError, match=r"'mine\.toml': not a TOML text file"):
        load_scenario("mine.toml")


@pytest.mark.parametrize(("args", "names"), [
    (["run", "paper-fig6", "--out", "r", "--seed", "-1"], "--seed"),
    (["run", "paper-fig6", "--out", "r", "--seed", "x"], "--seed"),
    (["analyze", "triangle3", "--out", "r", "--seed", "-1"], "--seed"),
    (["run", "nosuch", "--out", "r"], "'nosuch'"),
    (["run", "mydata", "--out", "r"], "'mydata': is a directory"),
    (["run", "bin.toml", "--out", "r"], "'bin.toml': not a TOML text file"),
    (["analyze", "triangle3", "--out", "r", "--samples", "1"], "--samples"),
    (["info", "nosuch"], "'nosuch'"),
    (["control", "nosuch", "--out", "r", "--no-stdin"], "'nosuch'"),
    (["fleet", "mydata"], "'mydata': is a directory"),
    (["pilot", "nosuch", "--port", "0"], "'nosuch'"),
    (["pilot", "--port", "99999"], "--port"),
    (["pilot", "--port", "0", "--acoustic-model", "mydata"], "--acoustic-model"),
])
def test_user_errors_are_one_line_naming_the_flag_or_file(tmp_path, cli_here, args, names):
    user_files(tmp_path)
    (tmp_path / "bin.toml").write_bytes(b"\xd0\xcf\x11\xe0")
    before = snapshot(tmp_path)
    res = cli_here(*args, cwd=tmp_path)
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and names in lines[0], res.stderr
    assert snapshot(tmp_path) == before


@pytest.mark.parametrize(("args", "names"), [
    (["run", "paper-fig6", "--out", "r", "--seed", "x"], "--seed"),  # argparse's check
    (["run", "bin.toml", "--out", "r"], "'bin.toml': not a TOML text file"),  # the command's
])
def test_a_user_error_ends_the_process_with_status_2_in_one_line(tmp_path, args, names):
    user_files(tmp_path)
    (tmp_path / "bin.toml").write_bytes(b"\xd0\xcf\x11\xe0")
    before = snapshot(tmp_path)
    res = cli(*args, cwd=tmp_path)
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and names in lines[0], res.stderr
    assert "Traceback" not in res.stderr
    assert snapshot(tmp_path) == before


def test_debug_shows_the_traceback(tmp_path):
    res = cli("--debug", "run", "nosuch", "--out", "r", cwd=tmp_path)
    assert res.returncode == 2
    assert "Traceback" in res.stderr and "'nosuch'" in res.stderr.splitlines()[-1]


def test_ctrl_c_inside_a_library_clean_up_is_still_an_interruption(tmp_path, monkeypatch, capsys):
    # numba interrupted while compiling raises its own RuntimeError on the way out; the user
    # pressed Ctrl-C, so the exit says interrupted (130), not a crash.
    with python_sigint_handler():  # (a background job's test run starts with SIGINT ignored)
        _library_clean_up_after_ctrl_c(tmp_path, monkeypatch, capsys)


def _library_clean_up_after_ctrl_c(tmp_path, monkeypatch, capsys):
    import clusterspace.sim.runner as runner
    from clusterspace.cli import main

    def interrupted_compile(*args, **kwargs):
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt:
            raise RuntimeError("no compiled object yet") from None

    monkeypatch.setattr(runner, "run", interrupted_compile)
    assert main(["run", "paper-fig7", "--out", str(tmp_path / "res")]) == 130
    assert "interrupted" in capsys.readouterr().err

    def interrupt_swallowed_then_failed(*args, **kwargs):
        # a library caught the KeyboardInterrupt and failed later with no trace of it
        try:
            # (raise_signal: in this thread at once; os.kill may reach another thread first)
            signal.raise_signal(signal.SIGINT)
            time.sleep(60)  # the handler raises before this starts
        except KeyboardInterrupt:
            pass
        raise RuntimeError("no compiled object yet for <Library 'select_loop'>")

    monkeypatch.setattr(runner, "run", interrupt_swallowed_then_failed)
    assert main(["run", "paper-fig7", "--out", str(tmp_path / "res")]) == 130
    assert "interrupted" in capsys.readouterr().err
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # restored

    def plain_bug(*args, **kwargs):
        raise RuntimeError("a real bug")

    monkeypatch.setattr(runner, "run", plain_bug)
    with pytest.raises(RuntimeError, match="a real bug"):
        main(["run", "paper-fig7", "--out", str(tmp_path / "res")])
