"""MISRA C:2012 (cppcheck's misra addon) over the generated C, against the deviation record.

``docs/misra-deviations.md`` lists, per scope (``controller``, ``plant``, ``harness binding``, ``kernels``),
every rule that still has findings.  A finding of a rule that is not listed for its scope fails; so does
any mandatory or required finding in template-written code (controller, plant, harness binding), whatever
the record says.

Default suite: the template-written files of a model of each method family, and the CasADi kernels of a few
small models (cppcheck needs minutes for the large kernels of blf_cl_ur5 and blf_cl_panda); ``-m slow``: the
template-written files and the kernels of every model.
"""
import re
from pathlib import Path

import pytest

import safegen.models as catalogue
from conftest import FAMILIES, require_tool
from safegen import misra

MODELS = catalogue.names()
#: the kernels analysed in the default suite: small, and between them every kind of CasADi output the
#: models use (plain SX functions; the qrqp QP solver runtime of cbf_reach_avoid)
KERNEL_MODELS = ("blf_cl_2dof", "issblf_tool_2dof", "cbf_reach_avoid")
#: scopes that must have no mandatory or required finding at all: everything safegen's templates write
CLEAN_SCOPES = misra.TEMPLATE_SCOPES
DOC = Path(__file__).resolve().parent.parent / "docs" / "misra-deviations.md"
#: a row: | rule (or cppcheck's id of its own finding) | category | scope | status | ...
_ROW = re.compile(r"^\|\s*(\d+\.\d+|[A-Za-z]\w*)\s*\|\s*(mandatory|required|advisory|cppcheck)\s*\|\s*"
                  r"(controller|plant|harness binding|kernels)\s*\|\s*(\w+)\s*\|")


def deviation_record() -> dict[tuple[str, str], tuple[str, str]]:
    """{(scope, rule): (category, status)} of docs/misra-deviations.md."""
    rows = {}
    for line in DOC.read_text().splitlines():
        m = _ROW.match(line)
        if m:
            rule, cat, scope, status = m.groups()
            assert (scope, rule) not in rows, f"rule {rule} is listed twice for scope {scope}"
            rows[(scope, rule)] = (cat, status)
    return rows


@pytest.fixture(scope="module")
def cppcheck():
    return require_tool("cppcheck")  # a cppcheck without its misra addon fails in misra.analyse


@pytest.fixture(scope="module")
def default_findings(cppcheck):
    """{model: findings}: the template-written files of a model of each family and of KERNEL_MODELS (every
    model's with -m slow); kernels of KERNEL_MODELS too."""
    names = [m for m in MODELS if m in FAMILIES or m in KERNEL_MODELS]
    return misra.findings_of_models(names, kernels=KERNEL_MODELS, cppcheck=cppcheck)


def _check(per_model, scopes):
    record = deviation_record()
    unrecorded, dirty = [], []
    for model, found in per_model.items():
        for f in found:
            if f.scope not in scopes:
                continue
            what = f"rule {f.rule} ({f.category})" if f.misra else f"cppcheck's own finding {f.rule}"
            where = f"{f.file}:{f.line}:{f.column}"
            if (f.scope, f.rule) not in record:
                unrecorded.append(f"{model}: {what} at {where}, scope {f.scope}")
            if f.scope in CLEAN_SCOPES and (not f.misra or f.category in ("mandatory", "required")):
                dirty.append(f"{model}: {what} at {where}")
    assert not dirty, "mandatory/required findings in template-written code that is clean:\n" + "\n".join(dirty)
    assert not unrecorded, ("findings of rules not in docs/misra-deviations.md for their scope (fix the "
                            "template, or record a deviation):\n" + "\n".join(unrecorded[:60]))


def test_deviation_record_is_consistent():
    record = deviation_record()
    assert len(record) > 10  # the table is read (a format change would silently empty it)
    for (scope, rule), (cat, status) in sorted(record.items()):
        expected = misra.categorise(rule) if rule[0].isdigit() else "cppcheck"
        assert cat == expected, f"rule {rule}: the record says {cat}, safegen.misra.CATEGORY says {expected}"
        if scope in CLEAN_SCOPES:
            assert cat == "advisory", f"{scope} is clean of mandatory/required rules; rule {rule} is {cat}"
        assert status == "deviation", f"rule {rule}, {scope}: status {status!r}; every row is a deviation"


def test_the_gate_flags_unrecorded_rules_and_required_findings_in_clean_scopes():
    """The check itself, on findings made up for the purpose (no cppcheck needed)."""
    out = "\n".join(["m_plant.c|3|5|misra-c2012-15.6|style", "m_plant.c|4|1|misra-c2012-2.5|style",
                     "m_controller.c|9|2|misra-c2012-21.3|style", "sg_harness_config.h|7|1|negativeIndex|error",
                     "m_controller_kernels.c|1|1|misra-c2012-8.4|style", "nofindings: junk"])
    found = misra.parse(out, "m")
    assert [(f.scope, f.rule) for f in found] == [
        ("controller", "21.3"), ("kernels", "8.4"), ("plant", "15.6"), ("plant", "2.5"),
        ("harness binding", "negativeIndex")]
    with pytest.raises(AssertionError, match="clean") as err:
        _check({"m": found}, misra.TEMPLATE_SCOPES)
    assert "15.6" in str(err.value) and "negativeIndex" in str(err.value) and "21.3" in str(err.value)
    assert "2.5" not in str(err.value)  # advisory and recorded for the plant
    advisory_recorded = misra.parse("m_controller.c|9|2|misra-c2012-15.5|style", "m")
    _check({"m": advisory_recorded}, misra.TEMPLATE_SCOPES)
    with pytest.raises(AssertionError, match="not in docs"):
        _check({"m": misra.parse("m_controller.c|9|2|misra-c2012-11.5|style", "m")}, misra.TEMPLATE_SCOPES)
    _check({"m": [f for f in found if f.scope == "kernels"]}, ("kernels",))


def test_template_written_code_against_deviation_record(default_findings):
    _check(default_findings, misra.TEMPLATE_SCOPES)


def test_kernels_of_small_models_against_deviation_record(default_findings):
    _check({m: default_findings[m] for m in KERNEL_MODELS}, ("kernels",))
    assert any(f.scope == "kernels" for m in KERNEL_MODELS for f in default_findings[m])


@pytest.mark.slow
def test_template_written_code_of_every_model_against_deviation_record(cppcheck):
    rest = [m for m in MODELS if m not in FAMILIES and m not in KERNEL_MODELS]
    _check(misra.findings_of_models(rest, kernels=False, cppcheck=cppcheck), misra.TEMPLATE_SCOPES)


@pytest.mark.slow
def test_kernels_of_every_model_against_deviation_record(cppcheck):
    rest = sorted((m for m in MODELS if m not in KERNEL_MODELS), key=misra.kernel_bytes, reverse=True)
    per_model = misra.findings_of_models(rest, cppcheck=cppcheck)  # the largest first: the two workers finish together
    _check(per_model, ("kernels",))
