"""Processor-in-the-loop (safegen pil, docs/pil.md): the controller on QEMU's emulated Cortex-M agrees with
the host's C run, and every protocol fault ends the run with a clear error and no QEMU left behind.

Agreement: the firmware computes the same C with the same IEEE arithmetic (GCC's -std=c99 contracts no
FMAs), so over a short window the double trajectories differ only where newlib's libm and glibc's round a
transcendental differently (<= 1 ulp each); the loop amplifies that little in 0.5 s.  Measured: <= 3e-13
relative (blf_cl_2dof, issblf_3dof, cbf_reach_avoid); the bound is DOUBLE_RTOL.  In single precision the
float libm functions differ by an ulp of float (6e-8) and the adaptive estimates integrate that: measured
2e-4 relative on blf_cl_2dof; the bound is SINGLE_RTOL.
"""
from __future__ import annotations

import json
import os
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import safegen.models as catalogue
from safegen import build, cli, pil
from safegen.params import parse_assignments

from conftest import require_tool

#: relative deviation (per column, of the column's largest magnitude) allowed between PIL and host runs
DOUBLE_RTOL = 1e-9
SINGLE_RTOL = 2e-3
WINDOW = "duration=0.5"


@pytest.fixture(scope="module", autouse=True)
def tools():
    require_tool("qemu-system-arm")
    require_tool("arm-none-eabi-gcc")


def _values(model, *sets, precision="double"):
    return model.resolve(parse_assignments(list(sets)), precision)


def _qemu_pids_for(path_fragment: str) -> list[int]:
    """Processes whose command line names path_fragment (our firmware): none may outlive a run."""
    pids = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().decode(errors="replace")
        except OSError:
            continue
        if "qemu-system-arm" in cmd and path_fragment in cmd:
            try:
                state = next(line for line in (d / "status").read_text().splitlines() if line.startswith("State:"))
            except (OSError, StopIteration):
                continue
            if "Z" not in state:
                pids.append(int(d.name))
    return pids


def _rel_dev(a: np.ndarray, b: np.ndarray) -> float:
    assert a.shape == b.shape
    scale = np.maximum(np.abs(b).max(axis=0), 1e-300)
    return float((np.abs(a - b).max(axis=0) / scale).max())


#: a short window of one model of every method family (chapters 2-7)
FAMILY_WINDOWS = [("blf_cl_2dof", WINDOW), ("issblf_3dof", WINDOW),
                  ("cbf_reach_avoid", "duration=3"),      # 0.1 s period: 30 steps
                  ("ilcbf_outdoor", "duration=2"), ("rsrl_orp", "duration=0.2"), ("iadp_pendulum", "duration=0.2"),
                  ("iadp_track_3dof", "duration=0.2")]


@pytest.mark.parametrize("name, window", FAMILY_WINDOWS)
def test_m7_double_matches_host(name, window, tmp_path):
    m = catalogue.load(name)
    values = _values(m, window)
    res = pil.run_pil(m, values, "cortex-m7", "double", out_dir=tmp_path)
    host = build.run_c(m, values)
    assert res.status == host.status and res.steps == host.steps
    assert {k: v["violations"] for k, v in res.monitors.items()} == {k: v["violations"] for k, v in host.monitors.items()}
    assert _rel_dev(res.data, host.data) <= DOUBLE_RTOL
    tgt = res.extra["target"]
    assert tgt["machine"] == "mps2-an500"
    ips = tgt["instructions_per_step"]
    assert 0 < ips["min"] <= ips["median"] <= ips["p99"] <= ips["max"]
    assert tgt["counter"]["instructions_per_tick"] == pytest.approx(40.0, rel=0.01)   # 1e9 / 25 MHz
    assert 0 < tgt["stack_high_water_bytes"] < tgt["stack_reserved_bytes"]
    assert tgt["params_bytes"]["target"] == tgt["params_bytes"]["host"]
    steps = (tmp_path / "pil_steps.csv").read_text().splitlines()
    assert steps[0] == "step,status,instructions,ticks,stack_high_water" and len(steps) == res.steps + 1
    assert not _qemu_pids_for(str(pil.firmware_dir(m, "cortex-m7")))


def test_m4f_single_matches_host(tmp_path):
    m = catalogue.load("blf_cl_2dof")
    values = _values(m, WINDOW, precision="single")
    res = pil.run_pil(m, values, "cortex-m4f", "single", out_dir=tmp_path)
    host = build.run_c(m, values, precision="single")
    assert res.status == host.status and res.steps == host.steps
    assert _rel_dev(res.data, host.data) <= SINGLE_RTOL
    tgt = res.extra["target"]
    assert tgt["machine"] == "mps2-an386" and tgt["precision"] == "single"
    assert json.loads((tmp_path / "harness_summary.json").read_text())["pil"]["real_bytes"] == 4


def test_cli_pil_writes_target_section(tmp_path, capsys):
    rc = cli.main(["pil", "blf_cl_2dof", "--target", "cortex-m7", "--set", "duration=0.05", "--out", str(tmp_path)])
    assert rc == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    tgt = summary["target"]
    assert summary["backend"] == "pil" and summary["steps"] == 50
    assert set(tgt["fits_period"]) == {"168", "216", "480"}
    assert tgt["image"]["flash_bytes"] > 0 and tgt["image"]["ram_bytes"] > 0
    out = capsys.readouterr().out
    assert "instructions per step" in out and "480 MHz" in out


def test_check_pil_compares_with_the_host_run(capsys):
    rc = cli.main(["check", "issblf_3dof", "--pil", "cortex-m7", "--set", "duration=0.1"])
    out = capsys.readouterr().out
    assert rc == 0 and "check: passed" in out and "status pil=ok host=ok; steps pil=100 host=100" in out
    assert "instructions per step on cortex-m7" in out


def test_check_pil_floor_is_the_precisions_own():
    from safegen import check, precision

    assert check.pil_perturbation("double") == check.PERTURBATION
    assert check.pil_perturbation("single") == precision.real("single").eps


def test_check_pil_refuses_another_plant(capsys):
    assert cli.main(["check", "issblf_3dof", "--pil", "cortex-m7", "--plant", "mujoco"]) == 2
    assert "--pil" in capsys.readouterr().err


# ------------------------------------------------------------------ faults
def _fault_run(tmp_path, **kw):
    """Run a short PIL window expected to fail; returns (the PilError, QEMU's process)."""
    m = catalogue.load("blf_cl_2dof")
    started = []
    with pytest.raises(pil.PilError) as err:
        pil.run_pil(m, _values(m, kw.pop("window", "duration=0.05")), "cortex-m7", "double", out_dir=tmp_path,
                    on_qemu_started=started.append, **kw)
    assert started, "QEMU was not started"
    assert started[0].poll() is not None, "QEMU still runs after the error"
    assert not _qemu_pids_for(str(pil.firmware_dir(m, "cortex-m7")))
    return str(err.value), started[0]


def test_corrupted_request_is_rejected_by_the_firmware(tmp_path):
    msg, _ = _fault_run(tmp_path, corrupt_step=3)
    assert "firmware rejected a frame" in msg and "bad CRC" in msg


def test_corrupted_reply_is_detected_by_the_host(tmp_path):
    msg, _ = _fault_run(tmp_path, defines={"PIL_FAULT_CORRUPT_REPLY_STEP": 4})
    assert "bad CRC in the firmware's reply" in msg


def test_firmware_that_stops_answering_times_out(tmp_path):
    t0 = time.monotonic()
    msg, _ = _fault_run(tmp_path, defines={"PIL_FAULT_HANG_AFTER_STEPS": 5}, reply_timeout_s=1.0)
    assert "timeout" in msg and "no complete reply" in msg
    assert time.monotonic() - t0 < 30


def test_hello_size_mismatch_is_refused(tmp_path):
    msg, _ = _fault_run(tmp_path, defines={"PIL_FAULT_PARAMS_DELTA": 8})
    assert "HELLO sizes differ" in msg and "refused" in msg


def test_qemu_killed_mid_run(tmp_path):
    def kill_soon(proc):
        def killer():
            deadline = time.monotonic() + 20
            steps = tmp_path / "pil_steps.csv"
            while time.monotonic() < deadline:     # wait until the loop runs, then kill QEMU
                if steps.exists() and len(steps.read_text().splitlines()) > 20:
                    break
                time.sleep(0.02)
            proc.kill()
        threading.Thread(target=killer, daemon=True).start()

    m = catalogue.load("blf_cl_2dof")
    started = []

    def on_start(proc):
        started.append(proc)
        kill_soon(proc)

    with pytest.raises(pil.PilError) as err:
        pil.run_pil(m, _values(m, "duration=60"), "cortex-m7", "double", out_dir=tmp_path, on_qemu_started=on_start)
    assert "QEMU exited" in str(err.value) or "closed" in str(err.value)
    assert started[0].poll() is not None
    assert not _qemu_pids_for(str(pil.firmware_dir(m, "cortex-m7")))


def test_unknown_target_machine():
    with pytest.raises(pil.PilError, match="no QEMU machine"):
        pil.machine_for("cortex-m33")


def test_period_verdicts():
    v = pil.period_verdicts(100_000, 1e-3, cpi=2.0, clocks_mhz=(168, 480))
    assert v["168"]["fits"] is False and v["480"]["fits"] is True
    assert v["480"]["worst_step_s"] == pytest.approx(2e5 / 480e6)


PROTOCOL_PROBE = r"""
#include <stdio.h>
#include "sg_pil_protocol.h"

static int feed_all(sg_pil_decoder_t *d, const uint8_t *p, size_t n)
{
    size_t i;
    int r = SG_PIL_MORE;
    for (i = 0; i < n && r == SG_PIL_MORE; ++i) {
        r = sg_pil_feed(d, p[i]);
    }
    return r;
}

int main(void)
{
    uint8_t payload[10], frame[64], noisy[80], rx[32], small[8];
    sg_pil_decoder_t d;
    size_t i, n;
    int r;
    for (i = 0; i < sizeof(payload); ++i) payload[i] = (uint8_t)(i * 37u);
    n = sg_pil_encode(frame, sizeof(frame), 0x03u, 0x1234u, payload, sizeof(payload));
    for (i = 0; i < n; ++i) printf("%02x", frame[i]);
    printf("\n");
    sg_pil_decoder_init(&d, rx, sizeof(rx));
    r = feed_all(&d, frame, n);
    printf("%d %u %u %u\n", r, (unsigned)d.type, (unsigned)d.seq, (unsigned)d.len);
    noisy[0] = 0x00u; noisy[1] = 0x11u;                          /* garbage before SOF is skipped */
    memcpy(noisy + 2, frame, n);
    printf("%d\n", feed_all(&d, noisy, n + 2));
    frame[SG_PIL_HEADER_BYTES + 3] ^= 0x40u;                     /* one flipped payload bit */
    printf("%d\n", feed_all(&d, frame, n));
    sg_pil_decoder_init(&d, small, sizeof(small));               /* announces more than the buffer holds */
    frame[SG_PIL_HEADER_BYTES + 3] ^= 0x40u;
    printf("%d\n", feed_all(&d, frame, n));
    printf("%u\n", (unsigned)sg_pil_encode(frame, 12u, 0x03u, 0u, payload, sizeof(payload)));  /* does not fit */
    return 0;
}
"""


def test_protocol_frames_crc32_and_decoder(tmp_path):
    """sg_pil_protocol.h: the frame layout and CRC-32 of docs/pil.md (zlib's crc32), the decoder's resync,
    CRC and length checks."""
    import struct
    import subprocess
    import zlib

    from safegen import export

    src = tmp_path / "probe.c"
    src.write_text(PROTOCOL_PROBE)
    exe = tmp_path / "probe"
    subprocess.run(["cc", "-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Werror", f"-I{export.HARNESS}", str(src),
                    "-o", str(exe)], check=True)
    lines = subprocess.run([str(exe)], check=True, capture_output=True, text=True).stdout.split()
    payload = bytes((i * 37) % 256 for i in range(10))
    body = struct.pack("<BHH", 0x03, 0x1234, len(payload)) + payload
    assert lines[0] == (b"\xa5" + body + struct.pack("<I", zlib.crc32(body))).hex()
    assert lines[1:5] == ["1", "3", str(0x1234), "10"]        # SG_PIL_FRAME, type, seq, len
    assert lines[5] == "1"                                     # resynchronised after garbage
    assert lines[6] == "2"                                     # SG_PIL_BAD_CRC
    assert lines[7] == "3"                                     # SG_PIL_TOO_LONG
    assert lines[8] == "0"                                     # encode refuses a too small buffer


def test_qemu_dies_with_a_killed_safegen():
    """Even SIGKILL of the Python process leaves no emulator running (PR_SET_PDEATHSIG)."""
    import signal
    import subprocess
    import sys

    code = ("import safegen.models as c\nfrom safegen import pil\nfrom safegen.params import parse_assignments\n"
            "m = c.load('blf_cl_2dof')\n"
            "pil.run_pil(m, m.resolve(parse_assignments(['duration=60'])), 'cortex-m7',\n"
            "            on_qemu_started=lambda p: print('QEMU', p.pid, flush=True))\n")
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        qpid = int(proc.stdout.readline().split()[1])
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        try:
            state = next(line for line in Path(f"/proc/{qpid}/status").read_text().splitlines()
                         if line.startswith("State:"))
        except (OSError, StopIteration):
            break                                   # gone
        if "Z" in state:
            break                                   # dead, waiting to be reaped by init
        time.sleep(0.05)
    else:
        pytest.fail(f"QEMU {qpid} still runs after its parent was killed")


def test_profile_attributes_every_counted_instruction_of_a_step():
    """safegen.benchmarks.pil_profile: per step, the instructions it attributes to the step's callees add
    up to the step's count by `safegen pil` (resolution one tick, 40 instructions, and a window that
    differs by the call and the timer reads), and the parts are the step's own (its kernels and the
    update law's solve)."""
    from safegen.benchmarks import pil_profile

    prof, counted = pil_profile.profile("blf_cl_2dof", "cortex-m7", ["duration=0.01"])
    assert len(prof) == len(counted) == 10
    for c, n in zip(prof, counted):
        assert abs(sum(c.values()) - int(n)) <= 200, (dict(c), int(n))
        assert c["sg_woodbury_solve"] > 0 and c["blf_cl_2dof_ck__f0"] > 0
