"""Processor-in-the-loop (``safegen pil``, docs/pil.md): the generated controller runs on an emulated
Cortex-M (QEMU's mps2 boards), the plant, the sensor and the scenario stay in the host's C harness.

* :func:`build_firmware` renders the firmware of ``codegen/templates/pil/`` (vector table and reset
  handler, the board's linker script, the porting layer, the portable protocol loop ``pil_main.c`` and the
  model binding ``pil_config.h``) into ``generated/[single/]<model>/build-pil-<target>/`` (not committed),
  compiles it with the target profile's flags and ``-Werror``, links it without start files (newlib's libm
  and ``memcpy``/``memset`` only) and measures the image with ``size``.  The parameter struct's layout is
  checked at build time: its ``sizeof`` on the target and on the host (footprint's probe) must agree.
* :func:`run_pil` starts QEMU (``-icount shift=0``: 1 ns of virtual time per instruction) with the UART on
  a Unix socket, runs the harness with ``--remote SOCKET`` and always stops QEMU afterwards, also on an
  error.  The frames are ``harness/sg_pil_protocol.h``; the harness's transport is a file descriptor, so
  the same harness drives a board on a serial port (``harness --remote /dev/ttyACM0``, docs/pil.md).
"""
from __future__ import annotations

import hashlib
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Mapping

import numpy as np

from . import __version__, build, export, footprint, targets
from .errors import BuildError, RunError
from .results import RunResult, atomic_write

QEMU = "qemu-system-arm"
#: Debian package of QEMU's Arm system emulator
QEMU_PACKAGE = "qemu-system-arm"
#: QEMU's instruction counting: virtual time advances 2^shift ns per instruction (shift=0: 1 ns)
ICOUNT = "shift=0"
#: bytes of stack the firmware reserves (painted at reset; the high-water mark is reported)
STACK_BYTES = 64 * 1024
#: seconds to wait for QEMU's socket to appear
QEMU_START_TIMEOUT_S = 10.0
#: seconds a single reply may take (the harness's --remote-timeout)
REPLY_TIMEOUT_S = 10.0
#: seconds to wait for QEMU to exit after SIGTERM before SIGKILL
QEMU_STOP_TIMEOUT_S = 5.0
#: the clocks at which the worst step is compared with the control period [MHz]: the Cortex-M4F of an
#: STM32F4 (168), the Cortex-M7 of an STM32F7 (216) and of an STM32H7 (480)
CLOCKS_MHZ = (168, 216, 480)
#: assumed cycles per instruction for the period verdict (QEMU counts instructions, not cycles: pipeline
#: stalls, flash wait states and FPU latencies are not modelled; 2 is a deliberately pessimistic mean)
CYCLES_PER_INSTRUCTION = 2.0
#: the harness's exit status for a PIL protocol or transport failure (sg_remote.h SG_REMOTE_EXIT)
REMOTE_EXIT = 3
#: templates of the firmware (codegen/templates/pil/) and the names they are rendered to
FIRMWARE_FILES = {"pil_main.c": "pil_main.c", "pil_port.h": "pil_port.h", "pil_port_mps2.c.j2": "pil_port_mps2.c",
                  "startup_cortexm.c.j2": "startup_cortexm.c", "link.ld.j2": "link.ld",
                  "pil_config.h.j2": "pil_config.h"}
#: the protocol header the firmware shares with the harness (part of the firmware's build stamp)
HARNESS_HEADERS = ("sg_pil_protocol.h",)


class PilError(RunError):
    """A PIL run failed: firmware build, QEMU, or the protocol (bad CRC, sequence, timeout, QEMU exit)."""


@dataclass(frozen=True)
class Machine:
    """A QEMU board that runs the firmware of one target profile (memory map of QEMU's hw/arm/mps2.c)."""

    name: str
    description: str
    flash_base: int
    flash_bytes: int
    ram_base: int
    ram_bytes: int
    uart_base: int
    uart_rx_irq: int
    sysclk_hz: int


_MPS2_MAP = dict(flash_base=0x00000000, flash_bytes=0x400000,   # ZBT SSRAM1, 4 MiB
                 ram_base=0x20000000, ram_bytes=0x400000,       # ZBT SSRAM 2&3, 4 MiB
                 uart_base=0x40004000,                          # CMSDK APB UART0
                 uart_rx_irq=0,                                 # its RX interrupt line (uartirq[0])
                 sysclk_hz=25_000_000)                          # SYSCLK_FRQ
#: target profile -> QEMU machine
MACHINES: dict[str, Machine] = {
    "cortex-m7": Machine("mps2-an500", "MPS2 with the AN500 FPGA image: Cortex-M7 with FPv5-D16", **_MPS2_MAP),
    "cortex-m4f": Machine("mps2-an386", "MPS2 with the AN386 FPGA image: Cortex-M4 with FPv4-SP", **_MPS2_MAP),
}


def machine_for(target: str) -> Machine:
    """The QEMU machine of ``target``; a PilError for a target without one."""
    if target not in MACHINES:
        raise PilError(f"no QEMU machine for target {target!r} in safegen pil: choose one of {', '.join(MACHINES)} "
                       "(the Cortex-M33's mps2-an505 has another memory map and UART layout; not ported yet)")
    return MACHINES[target]


def require_qemu() -> str:
    path = shutil.which(QEMU)
    if path is None:
        raise PilError(f"{QEMU} is not installed: `sudo apt-get install {QEMU_PACKAGE}` (or `bash "
                       ".ci/install-os-packages`)")
    return path


def firmware_dir(model, target: str, precision: str = "double") -> Path:
    """``generated/[single/]<model>/build-pil-<target>/`` (ignored by git like every ``build-*``)."""
    return build.model_dir(model, export.root_for(precision, model)) / f"build-pil-{target}"


def _run(cmd, cwd) -> str:
    proc = subprocess.run([str(c) for c in cmd], cwd=cwd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise BuildError(f"{' '.join(str(c) for c in cmd)} failed:\n{proc.stdout}{proc.stderr}")
    return proc.stdout


def check_layout(model, target: targets.Target, precision: str = "double") -> dict:
    """sizeof of the parameter struct on the target and on the host: they must be equal (INIT sends the
    host's bytes as they are).  Returns {"target": ..., "host": ...}; a BuildError if they differ."""
    tgt = footprint.struct_sizes(model, target, precision=precision)
    host = footprint.struct_sizes(model, targets.get(targets.HOST), precision=precision)
    if tgt["params"] != host["params"]:
        raise BuildError(f"{model.name}_params_t is {tgt['params']} bytes on {target.name} and {host['params']} on "
                         "the host: the INIT frame would be misread (parameters must be int and real members only)")
    return {"params_target": tgt["params"], "params_host": host["params"], "state_target": tgt["state"],
            "state_host": host["state"]}


def build_firmware(model, target: str = "cortex-m7", precision: str = "double",
                   defines: Mapping[str, int] | None = None, out: Path | None = None,
                   debug: bool = False) -> tuple[Path, dict]:
    """Render, compile and link the PIL firmware; returns the ELF and {"flash_bytes", "ram_bytes", "text",
    "data", "bss", "stack_reserved_bytes", "layout"}.  ``defines``: test hooks of pil_config.h (-D);
    ``debug``: with line information (-g, the same code; its own folder ``...-debug``, for profiling)."""
    t = targets.get(target)
    machine = machine_for(target)
    t.require_toolchain()
    root = export.root_for(precision, model)
    build.ensure_built(model, precision=precision)       # sources current (single: generated on demand)
    layout = check_layout(model, t, precision)
    src = build.model_dir(model, root)
    if out is None:
        out = firmware_dir(model, target, precision)
        if defines:   # a test firmware: its own folder, the regular one stays as it is
            out = out.with_name(out.name + "-" + "-".join(f"{k.lower()}{int(v)}" for k, v in sorted(defines.items())))
        if debug:
            out = out.with_name(out.name + "-debug")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    env = export.environment()
    ctx = dict(model=model.name, target=target, machine=machine, precision=precision, version=__version__,
               real="float" if precision == "single" else "double", stack_bytes=STACK_BYTES)
    for tmpl, name in FIRMWARE_FILES.items():
        text = env.get_template(f"pil/{tmpl}").render(**ctx)
        path = out / name
        if not path.exists() or path.read_text() != text:
            atomic_write(path, text)      # another process may be compiling this firmware's sources
    flags = [*t.cflags(precision), *(["-g"] if debug else []), "-ffunction-sections", "-fdata-sections",
             *(f"-D{k}={int(v)}" for k, v in sorted((defines or {}).items()))]
    incs = [f"-I{out}", f"-I{src}", f"-I{Path(export.HARNESS).resolve()}"]
    units = [src / f"{model.name}_controller.c", src / f"{model.name}_controller_kernels.c",
             out / "pil_main.c", out / "pil_port_mps2.c", out / "startup_cortexm.c"]
    objs = [out / (u.stem + ".o") for u in units]
    elf = out / "pil_firmware.elf"
    link = [t.cc, *t.flags, "-nostdlib", "-nostartfiles", f"-T{out / 'link.ld'}", "-Wl,--gc-sections",
            f"-Wl,-Map={out / 'pil_firmware.map'}", *objs, "-lm", "-lc", "-lgcc", "-o", elf]
    # rebuild only when a command, a source or a header changed (the stamp is their hash)
    digest = hashlib.sha256(repr((flags, incs, link)).encode())
    for f in sorted([*units, *src.glob("*.h"), *out.glob("*.h"), out / "link.ld",
                     *(Path(export.HARNESS) / h for h in HARNESS_HEADERS)]):
        digest.update(f.name.encode() + f.read_bytes())
    stamp = out / "pil_firmware.stamp"
    with build.model_lock(model, root, out.name):
        if not (elf.exists() and stamp.exists() and stamp.read_text() == digest.hexdigest()):
            stamp.unlink(missing_ok=True)
            for u, o in zip(units, objs):
                _run([t.cc, *flags, *incs, "-c", u, "-o", o], out)
            _run(link, out)
            stamp.write_text(digest.hexdigest())
    sizes = footprint.parse_size(_run([t.tool("size"), elf], out))
    text, data, bss = sizes.get("text", 0), sizes.get("data", 0), sizes.get("bss", 0)
    # bss includes the reserved stack (.stack is NOLOAD, counted by size as bss)
    return elf, {"flash_bytes": text + data, "ram_bytes": data + bss, "text": text, "data": data, "bss": bss,
                 "stack_reserved_bytes": STACK_BYTES, "layout": layout}


def _harness(model, precision: str) -> Path:
    """The model's harness, built if missing or older than its sources (the generated Makefile lists the
    PIL headers among the harness's prerequisites)."""
    return build.ensure_built(model, precision=precision)


def qemu_command(elf: Path, machine: Machine, socket_path: Path) -> list[str]:
    """QEMU with the board's UART0 on a listening Unix socket (the harness connects), no display, no
    monitor, no default devices, instruction counting."""
    return [QEMU, "-M", machine.name, "-nodefaults", "-display", "none", *(["-icount", ICOUNT] if ICOUNT else []),
            "-chardev", f"socket,id=pil,path={socket_path},server=on,wait=off", "-serial", "chardev:pil",
            "-kernel", str(elf)]


#: prctl(2) option: the signal the child gets when its parent dies (linux/prctl.h)
PR_SET_PDEATHSIG = 1


def _die_with_parent() -> None:
    """In QEMU's child process before exec (Linux): SIGKILL when safegen's process dies, so that not even a
    killed safegen leaves an emulator running.  A no-op where prctl is not available."""
    import ctypes
    import signal

    try:
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
    except (OSError, AttributeError):
        pass


def _stop(proc: subprocess.Popen | None) -> None:
    """Stop QEMU: SIGTERM, then SIGKILL; always reaped (no orphan or zombie)."""
    if proc is None:
        return
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=QEMU_STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def _stats(values: np.ndarray) -> dict:
    if values.size == 0:
        return {}
    s = np.sort(values)
    return {"median": int(s[s.size // 2]), "p99": int(s[int(0.99 * (s.size - 1))]), "max": int(s[-1]),
            "min": int(s[0]), "mean": float(np.mean(s))}


def period_verdicts(worst_instructions: int, control_period: float, cpi: float = CYCLES_PER_INSTRUCTION,
                    clocks_mhz=CLOCKS_MHZ) -> dict:
    """Whether the worst step fits the control period at each clock, assuming ``cpi`` cycles/instruction."""
    out = {}
    for mhz in clocks_mhz:
        t = worst_instructions * cpi / (mhz * 1e6)
        out[str(mhz)] = {"worst_step_s": t, "utilisation": t / control_period, "fits": bool(t <= control_period)}
    return out


def run_pil(model, values, target: str = "cortex-m7", precision: str = "double", out_dir: Path | None = None,
            defines: Mapping[str, int] | None = None, corrupt_step: int | None = None,
            reply_timeout_s: float = REPLY_TIMEOUT_S, run_timeout_s: float | None = None,
            on_qemu_started: Callable[[subprocess.Popen], None] | None = None,
            qemu_args: tuple[str, ...] = (), debug: bool = False) -> RunResult:
    """One closed-loop run with the controller on the emulated ``target``; returns the RunResult with
    ``extra["target"]`` (the summary's ``target`` section).  QEMU is stopped whatever happens.

    ``defines``/``corrupt_step`` are test hooks (a faulty firmware; a corrupted STEP request).
    ``on_qemu_started(proc)`` is called with QEMU's process once its socket exists (tests kill it).
    ``qemu_args`` are added to QEMU's command line and ``debug`` builds the firmware with line information
    (both for ``safegen.benchmarks.pil_profile``)."""
    machine = machine_for(target)
    qemu = require_qemu()
    elf, image = build_firmware(model, target, precision, defines, debug=debug)
    exe = _harness(model, precision)
    tmp_out = None
    if out_dir is None:
        tmp_out = tempfile.TemporaryDirectory()
        out_dir = Path(tmp_out.name)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    sock_dir = tempfile.mkdtemp(prefix="sg-pil-")          # short path: sun_path holds 108 bytes
    sock = Path(sock_dir) / "uart0.sock"
    proc = None
    try:
        cmd = qemu_command(elf, machine, sock)
        cmd[0] = qemu
        cmd[1:1] = list(qemu_args)
        qemu_log = open(Path(sock_dir) / "qemu.log", "wb")      # a file: a full pipe would stall QEMU
        try:
            proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=qemu_log, stderr=subprocess.STDOUT,
                                    preexec_fn=_die_with_parent if sys.platform.startswith("linux") else None)
        finally:
            qemu_log.close()
        deadline = time.monotonic() + QEMU_START_TIMEOUT_S
        while not sock.exists():
            if proc.poll() is not None:
                err = (Path(sock_dir) / "qemu.log").read_text(errors="replace")
                raise PilError(f"QEMU exited ({proc.returncode}) before opening its socket: {err.strip()}")
            if time.monotonic() > deadline:
                raise PilError(f"QEMU did not open {sock} within {QEMU_START_TIMEOUT_S:g} s")
            time.sleep(0.01)
        if on_qemu_started is not None:
            on_qemu_started(proc)
        pfile = out_dir / "params.txt"
        build.write_params_file(pfile, model, values)
        hcmd = [str(exe), "--params", str(pfile), "--out", str(out_dir), "--remote", str(sock),
                "--remote-real", "4" if precision == "single" else "8",
                "--remote-timeout", str(int(reply_timeout_s * 1000))]
        if corrupt_step is not None:
            hcmd += ["--remote-corrupt", str(int(corrupt_step))]
        steps = int(model.scenario.steps(values))
        timeout = run_timeout_s if run_timeout_s is not None else 60.0 + steps * reply_timeout_s
        try:
            hp = subprocess.run(hcmd, capture_output=True, text=True, timeout=timeout)
        except subprocess.TimeoutExpired as exc:
            raise PilError(f"the PIL run did not finish within {timeout:g} s") from exc
        if hp.returncode != 0:
            qemu_state = "" if proc.poll() is None else f" (QEMU exited with status {proc.returncode})"
            kind = "protocol/transport failure" if hp.returncode == REMOTE_EXIT else f"harness failed ({hp.returncode})"
            raise PilError(f"{kind}{qemu_state}: {hp.stderr.strip()}")
        res = _result(model, out_dir, precision)
    finally:
        _stop(proc)
        shutil.rmtree(sock_dir, ignore_errors=True)
        if tmp_out is not None:
            tmp_out.cleanup()
    res.extra["target"] = _target_section(model, values, res, target, machine, precision, image)
    return res


def _result(model, out_dir: Path, precision: str) -> RunResult:
    res = build.read_harness_result(model, out_dir, "pil", precision, error=PilError)
    steps = np.genfromtxt(out_dir / "pil_steps.csv", delimiter=",", names=True, dtype=np.int64, ndmin=1)
    res.extra["pil"] = res.extra["summary"].get("pil", {})
    res.extra["pil_steps"] = steps
    return res


def _target_section(model, values, res: RunResult, target: str, machine: Machine, precision: str,
                    image: dict) -> dict:
    pil = res.extra["pil"]
    steps = res.extra["pil_steps"]
    instr = np.asarray(steps["instructions"], dtype=np.int64) if steps.size else np.zeros(0, np.int64)
    ipt = pil.get("instructions_per_tick_milli", 0) / 1000.0
    stats = _stats(instr)
    h = float(values["control_period"][0])
    return {
        "target": target,
        "machine": machine.name,
        "emulator": f"{QEMU} -icount {ICOUNT} (1 ns of virtual time per instruction)",
        "precision": precision,
        "cpuid": f"0x{int(pil.get('cpuid', 0)):08X}",
        "instructions_per_step": stats,
        "counter": {"source": f"SysTick on the processor clock ({machine.sysclk_hz / 1e6:g} MHz SYSCLK of "
                              f"{machine.name}), calibrated at boot with a counted loop",
                    "instructions_per_tick": ipt,
                    "resolution_instructions": ipt,
                    "overhead_ticks_subtracted": pil.get("overhead_ticks")},
        "stack_high_water_bytes": pil.get("stack_high_water_bytes"),
        "stack_reserved_bytes": pil.get("stack_reserved_bytes"),
        "image": {k: image[k] for k in ("flash_bytes", "ram_bytes", "text", "data", "bss")},
        "params_bytes": {"target": image["layout"]["params_target"], "host": image["layout"]["params_host"]},
        "state_bytes_target": pil.get("state_bytes"),
        "control_period_s": h,
        "cycles_per_instruction_assumed": CYCLES_PER_INSTRUCTION,
        "fits_period": period_verdicts(stats.get("max", 0), h) if stats else {},
    }


def target_table(section: dict) -> list[str]:
    """The short table `safegen pil` prints."""
    ips = section["instructions_per_step"]
    lines = [f"target {section['target']} on QEMU {section['machine']} ({section['precision']} precision)",
             f"  instructions per step  median {ips.get('median', '-')}  p99 {ips.get('p99', '-')}  "
             f"max {ips.get('max', '-')}  (resolution {section['counter']['resolution_instructions']:g} instructions)",
             f"  stack high-water       {section['stack_high_water_bytes']} of {section['stack_reserved_bytes']} bytes",
             f"  image                  flash {section['image']['flash_bytes']} B, RAM {section['image']['ram_bytes']} B "
             "(incl. the reserved stack)",
             f"  worst step vs period {section['control_period_s']:g} s at "
             f"{section['cycles_per_instruction_assumed']:g} cycles/instruction:"]
    for mhz, v in section["fits_period"].items():
        lines.append(f"    {mhz:>4} MHz  {v['worst_step_s'] * 1e6:10.1f} us  {100 * v['utilisation']:6.2f} %  "
                     + ("fits" if v["fits"] else "DOES NOT FIT"))
    return lines
