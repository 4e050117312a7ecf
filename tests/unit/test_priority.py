"""transport/priority.py through real child processes: the nice value and the autogroup's, and what it buys."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from transport.priority import AUTOGROUP, lower_priority, starved_note

REPO = Path(__file__).resolve().parents[2]
needs_autogroup = pytest.mark.skipif(not AUTOGROUP.exists(), reason="this kernel has no autogroup scheduling")

LOWER = """
import os, sys
from transport.priority import lower_priority
lowered = lower_priority(int(sys.argv[1]))
# A process in the first session's group (never under setsid, as under some CI runners) reads an
# empty file: the kernel shows only groups that sessions made.
group = open("/proc/self/autogroup").read().split()
print(lowered, os.getpriority(os.PRIO_PROCESS, 0), group[-1] if group else "none", flush=True)
"""

SPIN = """
import os, sys, time
os.sched_setaffinity(0, {int(sys.argv[1])})
if sys.argv[2] != "0":
    from transport.priority import lower_priority
    lower_priority(int(sys.argv[2]))
print("READY", flush=True)
end = time.monotonic() + float(sys.argv[3])
while time.monotonic() < end:
    pass
print(time.process_time(), flush=True)
"""


def _python(code: str, *args: str, own_session: bool) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-c", code, *args], cwd=REPO, stdout=subprocess.PIPE, text=True,
                            start_new_session=own_session)  # fmt: skip


@needs_autogroup
def test_a_session_leader_lowers_its_autogroup_to_its_nice_value() -> None:
    child = _python(LOWER, "7", own_session=True)
    out, _ = child.communicate(timeout=60.0)
    assert child.returncode == 0
    assert out.split() == ["True", "7", "7"]


@needs_autogroup
def test_a_process_sharing_its_session_leaves_the_group_alone() -> None:
    # The child shares this process's session (a robot started by hand in a shell): lowering the
    # group would slow everything in the session, so only the process's own nice value changes.
    group_before = AUTOGROUP.read_text()
    child = _python(LOWER, "5", own_session=False)
    out, _ = child.communicate(timeout=60.0)
    assert child.returncode == 0
    lowered, nice, _group_nice = out.split()
    assert (lowered, nice) == ("False", "5")
    assert AUTOGROUP.read_text() == group_before


def test_a_negative_increment_is_refused() -> None:
    with pytest.raises(ValueError, match="increment"):
        lower_priority(-1)


@needs_autogroup
def test_a_lowered_process_in_its_own_session_yields_the_core_to_one_at_nice_0() -> None:
    """Two busy loops on one core, each leading its own session (as gather3d run starts its children):
    the one that lowered its priority gets a small share. (os.nice alone: an equal share, measured.)"""
    cpu = sorted(os.sched_getaffinity(0))[0]
    spin_s = 2.0
    children = [_python(SPIN, str(cpu), increment, str(spin_s), own_session=True) for increment in ("0", "19")]
    try:
        for child in children:
            assert child.stdout is not None
            assert child.stdout.readline().strip() == "READY"
        t0 = time.monotonic()
        outs = [child.communicate(timeout=60.0)[0] for child in children]
    finally:
        for child in children:
            if child.poll() is None:
                child.kill()
                child.wait()
    normal_cpu_s, lowered_cpu_s = (float(out.split()[-1]) for out in outs)
    assert time.monotonic() - t0 < 30.0
    if normal_cpu_s < 0.3:  # other work took the core: the shares of two loops say nothing then
        pytest.skip(f"the machine is too busy to judge: the nice-0 loop got {normal_cpu_s:.2f} s of {spin_s} s")
    assert lowered_cpu_s < 0.25 * normal_cpu_s, (normal_cpu_s, lowered_cpu_s)


SHOW = """
import os, sys
group = open("/proc/self/autogroup").read().split()
print(os.getpriority(os.PRIO_PROCESS, 0), group[-1] if group else "none", "numpy" in sys.modules, flush=True)
"""


@needs_autogroup
def test_the_launcher_runs_its_program_lowered_from_the_first_instruction() -> None:
    # The program's first line already runs at the launcher's nice value and in a lowered group,
    # and the launcher loaded nothing heavy before (a robot's imports then all run lowered).
    child = subprocess.Popen([sys.executable, "-m", "transport.lowered", "7", "--", sys.executable, "-c", SHOW],
                             cwd=REPO, stdout=subprocess.PIPE, text=True, start_new_session=True)  # fmt: skip
    out, _ = child.communicate(timeout=60.0)
    assert child.returncode == 0
    assert out.split() == ["7", "7", "False"]


def test_the_launcher_keeps_its_pid_for_the_program() -> None:
    # exec, not a child of its own: the orchestrator signals and reaps the pid it started.
    program = [sys.executable, "-c", "import os; print(os.getpid())"]
    child = subprocess.Popen([sys.executable, "-m", "transport.lowered", "0", "--", *program], cwd=REPO,
                             stdout=subprocess.PIPE, text=True)  # fmt: skip
    out, _ = child.communicate(timeout=60.0)
    assert int(out) == child.pid


@pytest.mark.parametrize(
    ("args", "code", "said"),
    [
        (["x", "--", "true"], 2, "INCREMENT must be an int"),
        (["-3", "--", "true"], 2, "INCREMENT must be an int >= 0"),
        (["3", "true"], 2, "usage:"),
        (["3", "--", "/nonexistent/program"], 127, "cannot run '/nonexistent/program'"),
    ],
)
def test_the_launcher_refuses_bad_arguments_in_one_line(args: list[str], code: int, said: str) -> None:
    done = subprocess.run([sys.executable, "-m", "transport.lowered", *args], cwd=REPO, capture_output=True,
                          text=True, timeout=60.0, check=False)  # fmt: skip
    assert done.returncode == code
    assert said in done.stderr
    assert "Traceback" not in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1


def test_a_start_that_timed_out_on_a_busy_machine_says_why(monkeypatch: pytest.MonkeyPatch) -> None:
    cores = len(os.sched_getaffinity(0))
    monkeypatch.setattr(os, "getloadavg", lambda: (cores + 0.5, 0.0, 0.0))
    assert f"load average is {cores + 0.5:.1f} on {cores} cores: they run at nice 19" in starved_note(19)
    monkeypatch.setattr(os, "getloadavg", lambda: (cores - 0.5, 0.0, 0.0))
    assert starved_note(19) == ""
