"""MISRA C:2012 findings of the generated C, by cppcheck's misra addon.

``python -m safegen.misra [MODEL ...] [--no-kernels] [--scope SCOPE ...]`` prints the findings per model,
scope and rule (with the rule's MISRA category); ``tests/test_misra.py`` compares them with the deviation
record ``docs/misra-deviations.md``.

What is analysed: the model's translation units as the harness build compiles them -- the controller, the
plant, the CasADi kernels and ``harness/sg_harness.c`` (the one translation unit that includes the harness
binding ``sg_harness_config.h``) -- in one cppcheck run, so that the addon's cross-translation-unit rules
(unused macros, linkage, identifier uniqueness) see the whole program.  Only the build configuration is
checked (no macro defined; ``-D__STDC_VERSION__=199901L`` makes cppcheck check that one configuration,
not every ``#ifdef`` combination).  Each finding belongs to a scope by the file it is reported in:

=================== ============================================================ ===================
scope               files                                                        written by
=================== ============================================================ ===================
``controller``      ``<model>_controller.{c,h}``                                 ``<method>_controller.{c,h}.j2``, ``common.j2``
``plant``           ``<model>_plant.{c,h}``                                      ``plant.{c,h}.j2``
``harness binding`` ``sg_harness_config.h``                                      ``harness_config.h.j2``
``kernels``         ``<model>_{controller,plant,scenario}_kernels.{c,h}``        CasADi's CodeGenerator
``harness``         ``sg_harness.c``                                             by hand (the test runner; not generated)
=================== ============================================================ ===================

cppcheck has no rule texts (MISRA's are licensed), so the addon reports rule numbers only; the category
of each rule is the table ``CATEGORY`` below.
"""
from __future__ import annotations

import argparse
import collections
import os
import re
import shutil
import subprocess
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from .export import GENERATED, HARNESS

#: MISRA C:2012 (with Amendments 1 and 2) category of every rule the addon has reported on the generated code
#: and the harness, as the standard classifies it (its guideline headers and Appendix A "Summary of
#: guidelines").  The comments paraphrase the rules' subjects.
#: A rule not in this table makes ``categorise`` raise: look its category up and add it here.
CATEGORY = {
    "2.2": "required",    # no dead code
    "2.5": "advisory",    # unused macro declarations
    "8.4": "required",    # compatible declaration visible when an external object/function is defined
    "8.7": "advisory",    # no external linkage if referenced in one translation unit only
    "8.9": "advisory",    # object defined at block scope if used in one function only
    "9.3": "required",    # arrays not partially initialised
    "10.1": "required",   # operands of an appropriate essential type
    "10.3": "required",   # assignment to a narrower or different essential type category
    "10.4": "required",   # usual arithmetic conversions on operands of the same essential type category
    "10.6": "required",   # composite expression assigned to a wider essential type
    "10.8": "required",   # composite expression cast to a different category or wider type
    "11.3": "required",   # no cast between pointers to different object types
    "11.5": "advisory",   # no conversion from pointer to void into pointer to object
    "11.9": "required",   # the macro NULL is the only integer null pointer constant
    "12.1": "advisory",   # precedence of operators explicit
    "12.3": "advisory",   # no comma operator
    "13.3": "advisory",   # ++/-- the only side effect of a full expression
    "13.4": "advisory",   # result of an assignment not used
    "14.2": "required",   # for loops well-formed
    "14.4": "required",   # controlling expression essentially Boolean
    "15.4": "advisory",   # at most one break or goto terminating an iteration statement
    "15.5": "advisory",   # single point of exit at the end of a function
    "15.6": "required",   # bodies of iteration/selection statements compound statements
    "15.7": "required",   # if ... else if terminated by else
    "16.4": "required",   # every switch statement has a default label
    "16.6": "required",   # every switch statement has at least two switch-clauses
    "17.7": "required",   # value returned by a non-void function used
    "17.8": "advisory",   # function parameter not modified
    "18.4": "advisory",   # no +, -, +=, -= on pointers
    "19.2": "advisory",   # the union keyword not used
    "20.10": "advisory",  # no # and ## preprocessor operators
    "21.1": "required",   # no #define / #undef of reserved identifiers
    "21.3": "required",   # no <stdlib.h> memory allocation
    "21.6": "required",   # no <stdio.h> input/output
    "21.9": "required",   # no bsearch / qsort
    "21.10": "required",  # no <time.h>
    "21.15": "required",  # memcpy/memmove/memcmp pointer arguments to compatible types
}
CATEGORIES = ("mandatory", "required", "advisory")

SCOPES = ("controller", "plant", "harness binding", "kernels", "harness")
#: the scopes whose code is written by safegen's templates
TEMPLATE_SCOPES = ("controller", "plant", "harness binding")


@dataclass(frozen=True, order=True)
class Finding:
    file: str
    line: int
    column: int
    rule: str      # "15.5"; cppcheck's own (non-MISRA) messages keep their id, e.g. "syntaxError"
    scope: str

    @property
    def misra(self) -> bool:
        return self.rule[:1].isdigit()

    @property
    def category(self) -> str:
        return categorise(self.rule)


def categorise(rule: str) -> str:
    try:
        return CATEGORY[rule]
    except KeyError:
        raise KeyError(f"MISRA C:2012 rule {rule} has no category in safegen.misra.CATEGORY; add it") from None


def scope_of(file: str, model: str) -> str:
    name = Path(file).name
    if name == "sg_harness_config.h":
        return "harness binding"
    if name == "sg_harness.c":
        return "harness"
    if re.fullmatch(rf"{re.escape(model)}_(controller|plant|scenario)_kernels\.[ch]", name):
        return "kernels"
    if re.fullmatch(rf"{re.escape(model)}_controller\.[ch]", name):
        return "controller"
    if re.fullmatch(rf"{re.escape(model)}_plant\.[ch]", name):
        return "plant"
    raise ValueError(f"finding in {file}, which belongs to no scope of model {model}")


def cppcheck_command(cppcheck: str = "cppcheck") -> list[str]:
    return [cppcheck, "--addon=misra", "--std=c99", "--language=c", "-D__STDC_VERSION__=199901L", "-I.",
            "--quiet", "--suppress=missingIncludeSystem", "--error-exitcode=0",
            "--template={file}|{line}|{column}|{id}|{severity}"]


_LINE = re.compile(r"^(?P<file>[^|\n]+)\|(?P<line>\d+)\|(?P<col>\d+)\|(?P<id>[\w.-]+)\|(?P<sev>\w+)$")


def parse(text: str, model: str) -> list[Finding]:
    """Findings of cppcheck's output (its --template above), deduplicated and sorted."""
    out = set()
    for ln in text.splitlines():
        m = _LINE.match(ln.strip())
        if m is None:
            continue
        rid = m["id"]
        rule = rid[len("misra-c2012-"):] if rid.startswith("misra-c2012-") else rid
        if rule in ("checkersReport", "missingInclude", "toomanyconfigs"):
            continue
        out.add(Finding(Path(m["file"]).name, int(m["line"]), int(m["col"]), rule, scope_of(m["file"], model)))
    return sorted(out)


def sources(model: str, kernels: bool = True, root: Path = GENERATED) -> list[Path]:
    """The translation units analysed for ``model`` (kernel sources only if ``kernels``)."""
    d = Path(root) / model
    tus = [d / f"{model}_controller.c", d / f"{model}_plant.c"]
    if kernels:
        tus += [d / f"{model}_{part}_kernels.c" for part in ("controller", "plant", "scenario")]
    return tus + [Path(HARNESS) / "sg_harness.c"]


def kernel_bytes(model: str, root: Path = GENERATED) -> int:
    """Size of the model's CasADi kernel sources (cppcheck's time grows with it)."""
    return sum(f.stat().st_size for f in (Path(root) / model).glob("*_kernels.c"))


def analyse(model: str, kernels: bool = True, root: Path = GENERATED, cppcheck: str = "cppcheck"
            ) -> tuple[list[Finding], float]:
    """Run cppcheck's misra addon over ``model``'s generated code: (findings, CPU seconds used).

    The files are copied to a temporary directory first, so that the addon's dump files never land in the
    source tree.  Without ``kernels`` the CasADi kernel sources are not analysed and findings in kernel
    files are dropped (their headers are still parsed, as the template-written files include them, but
    the cross-translation-unit rules would see only part of them); the findings of the template-written
    files are the same either way."""
    d = Path(root) / model
    with tempfile.TemporaryDirectory(prefix=f"sg_misra_{model}_") as tmp:
        for f in sorted(d.glob("*.[ch]")):
            shutil.copyfile(f, Path(tmp, f.name))
        shutil.copyfile(Path(HARNESS) / "sg_harness.c", Path(tmp, "sg_harness.c"))
        names = [p.name for p in sources(model, kernels, root)]
        proc = subprocess.Popen(cppcheck_command(cppcheck) + names, cwd=tmp, stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, text=True)
        out = proc.stdout.read()
        proc.stdout.close()
        _, status, usage = os.wait4(proc.pid, 0)
        code = proc.returncode = os.waitstatus_to_exitcode(status)
    if code != 0 or "misra-c2012-" not in out:
        # the addon always reports on harness/sg_harness.c (it uses stdio and the heap): no MISRA finding at
        # all means that the addon did not run (cppcheck exits 0 when it cannot find or start an addon)
        raise RuntimeError(f"cppcheck's misra addon did not run on {model} (exit {code}):\n{out[-4000:]}")
    found = parse(out, model)
    if not kernels:
        found = [f for f in found if f.scope != "kernels"]
    return found, usage.ru_utime + usage.ru_stime


def findings(model: str, kernels: bool = True, root: Path = GENERATED, cppcheck: str = "cppcheck"
             ) -> list[Finding]:
    """The findings of ``analyse``."""
    return analyse(model, kernels, root, cppcheck)[0]


def findings_of_models(models: list[str], kernels=True, jobs: int = 2, **kw) -> dict[str, list[Finding]]:
    """``findings`` of several models, ``jobs`` cppcheck processes at a time; ``kernels``: True, False or
    the collection of models whose kernels are analysed."""
    with_kernels = (lambda m: kernels) if isinstance(kernels, bool) else (lambda m: m in kernels)
    with ThreadPoolExecutor(max_workers=max(1, jobs)) as pool:
        res = pool.map(lambda m: findings(m, kernels=with_kernels(m), **kw), models)
        return dict(zip(models, res))


def counts(found: list[Finding]) -> dict[tuple[str, str], int]:
    """{(scope, rule): number of findings}."""
    return dict(collections.Counter((f.scope, f.rule) for f in found))


def _rule_key(rule: str):
    return tuple(int(x) for x in rule.split(".")) if rule[:1].isdigit() else (999, rule)


def report(per_model: dict[str, list[Finding]], scopes=SCOPES) -> str:
    """Plain-text table: model, scope, rule, category, count (and a total per scope and category)."""
    lines = [f"{'model':28s} {'scope':16s} {'rule':8s} {'category':10s} {'count':>5s}"]
    total = collections.Counter()
    for model, found in per_model.items():
        for (scope, rule), n in sorted(counts(found).items(), key=lambda kv: (kv[0][0], _rule_key(kv[0][1]))):
            if scope not in scopes:
                continue
            cat = categorise(rule) if rule[:1].isdigit() else "tool"
            lines.append(f"{model:28s} {scope:16s} {rule:8s} {cat:10s} {n:5d}")
            total[(scope, cat)] += n
    lines.append("")
    for (scope, cat), n in sorted(total.items()):
        lines.append(f"total {scope:16s} {cat:10s} {n:6d}")
    return "\n".join(lines)


def main(argv=None) -> int:
    from . import models as catalogue

    ap = argparse.ArgumentParser(prog="python -m safegen.misra", description=__doc__.split("\n\n")[0])
    ap.add_argument("models", nargs="*", help="models (default: all)")
    ap.add_argument("--no-kernels", action="store_true", help="do not analyse the CasADi kernel sources")
    ap.add_argument("--scope", action="append", choices=SCOPES, help="print only these scopes")
    ap.add_argument("--list", action="store_true",
                    help="print every finding (file:line:column rule category) instead of the counts")
    ap.add_argument("--jobs", type=int, default=2)
    a = ap.parse_args(argv)
    if shutil.which("cppcheck") is None:
        print("cppcheck is not installed (bash .ci/install-os-packages)", file=sys.stderr)
        return 2
    models = a.models or catalogue.names()
    per_model = findings_of_models(models, kernels=not a.no_kernels, jobs=a.jobs)
    scopes = tuple(a.scope) if a.scope else SCOPES
    if a.list:
        for model, found in per_model.items():
            for f in found:
                if f.scope in scopes:
                    cat = f.category if f.misra else "tool"
                    print(f"{model}/{f.file}:{f.line}:{f.column}: {f.rule} ({cat})")
    else:
        print(report(per_model, scopes))
    return 0


if __name__ == "__main__":
    sys.exit(main())
