"""``safegen report``: the catalogue as a static HTML site, one page per model and an index.

For each model the site shows its default scenario's C run. It reuses ``runs/MODEL/c/`` when that run
has the same parameters and the same generated code (``export.manifest_digest``); otherwise it runs the
scenario there. A page has the model's figures (``safegen.plots``), its metrics, and every claim
(``spec.Claim``: the scenario's monitors and what the model declares the dissertation states) next
to the measured value, with a verdict. The index lists every model with its verdict. The chapter
narratives (``docs/*.md``) are copied next to the pages and linked.

Pages are rendered from Jinja2 templates (``templates/report/``) and written atomically.
"""
from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path
from typing import Callable, Iterable

from . import build, export
from .report import value_text

DOCS_DIR = Path(__file__).resolve().parent.parent / "docs"
#: the narrative page of each chapter, by the chapter number of the model's section
CHAPTER_DOCS = {"2": "chapter2.md", "3": "chapter3.md", "4": "chapter4.md", "5": "chapter5.md",
                "6": "chapters6-7.md", "7": "chapters6-7.md"}


def _chapter(model) -> str | None:
    sec = model.section.replace("Sec.", "").strip()
    return sec.split(".")[0] if sec[:1].isdigit() else None


def reusable(model, summary: dict, values) -> bool:
    """Whether ``summary`` is a C run of ``model``'s default scenario on its generated plant with the code
    generated now."""
    from .params import format_value

    expected = {p.name: format_value(values[p.name], p.integer) for p in model.param_set}
    return (summary.get("model") == model.name and summary.get("backend") == "c"
            and summary.get("precision", "double") == "double"
            and summary.get("plant", {"kind": "generated"}).get("kind") == "generated"
            and summary.get("params_text") == expected and summary.get("code") == export.manifest_digest(model.name)
            and bool(summary.get("code")))


def run_for(model, runs: Path, rerun: bool = False) -> tuple[Path, dict, bool]:
    """(run folder, summary, reused) of the default scenario's C run in ``runs/MODEL/c``."""
    from .results import build_summary, write_summary

    run_dir = runs / model.name / "c"
    values = model.resolve()
    sj = run_dir / "summary.json"
    if not rerun and sj.is_file():
        try:
            summary = json.loads(sj.read_text())
        except (OSError, ValueError):
            summary = {}
        if isinstance(summary, dict) and reusable(model, summary, values) and (run_dir / "trajectory.csv").is_file():
            return run_dir, summary, True
    res = build.run_c(model, values, out_dir=run_dir)
    summary = build_summary(model, values, res)
    summary["plant"] = {"kind": "generated"}
    summary["code"] = export.manifest_digest(model.name)
    write_summary(sj, summary)
    return run_dir, summary, False


def claim_rows(model, metrics: dict) -> list[dict]:
    rows = []
    for c in model.all_claims():
        v = metrics.get(c.metric)
        rows.append(dict(text=c.text, source=c.source, test=f"{c.metric} {c.op} {c.value:g}",
                         measured=value_text(v), holds=c.holds(metrics), note=c.note))
    return rows


def _page_data(model, run_dir: Path, summary: dict, reused: bool, out: Path, docs: dict) -> dict:
    from . import plots

    figdir = out / model.name
    figures = plots.plot_run(model, run_dir, figdir, "png")
    metrics = summary.get("metrics", {})
    claims = claim_rows(model, metrics)
    ch = _chapter(model)
    doc = docs.get(CHAPTER_DOCS.get(ch, ""))
    return dict(
        name=model.name, title=model.title, section=model.section, href=f"{model.name}.html",
        backend=summary.get("backend"), duration=summary.get("duration"), period=summary.get("control_period"),
        steps=summary.get("steps"), steps_planned=summary.get("steps_planned"), status=summary.get("status"),
        reused=reused, command=f"safegen run {model.name}", claims=claims,
        holding=sum(c["holds"] for c in claims), holds=all(c["holds"] for c in claims) and
        summary.get("status") == "ok",
        metrics=[(k, value_text(v)) for k, v in metrics.items() if k != "monitors"],
        figures=[dict(src=f"{model.name}/{p.name}", alt=p.stem.replace("-", " ")) for p in figures],
        doc=doc, doc_label=CHAPTER_DOCS.get(ch, ""), notes=model.notes if len(model.notes) < 2000 else "",
        departures=[dict(text=d.text, restore=f"safegen run {model.name} {d.restore}") for d in model.departures],
    )


def build_site(names: Iterable[str], out: Path, runs: Path = Path("runs"), rerun: bool = False,
               say: Callable[[str], None] = lambda s: None) -> Path:
    """Write the site for ``names`` into ``out`` (replaced as a whole when complete); returns index.html."""
    import safegen.models as catalogue

    names = list(names)
    env = export.environment()
    env.autoescape = True
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".report-", dir=out.parent))
    try:
        (tmp / "docs").mkdir()
        docs = {}
        for md in sorted(DOCS_DIR.glob("*.md")):
            shutil.copy2(md, tmp / "docs" / md.name)
            docs[md.name] = f"docs/{md.name}"
        pages = []
        for i, name in enumerate(names, 1):
            m = catalogue.load(name)
            run_dir, summary, reused = run_for(m, runs, rerun)
            say(f"  [{i}/{len(names)}] {name}: {'reused' if reused else 'ran'} {run_dir}, drawing its figures")
            p = _page_data(m, run_dir, summary, reused, tmp, docs)
            text = env.get_template("report/model.html.j2").render(title=f"{name}: safegen report", p=p,
                                                                     images=len(p["figures"]))
            (tmp / p["href"]).write_text(text)
            pages.append(p)
        chapters = sorted({v for v in CHAPTER_DOCS.values()})
        index = env.get_template("report/index.html.j2").render(
            title="safegen report", pages=pages, images=0,
            docs=[(c.replace(".md", ""), docs[c]) for c in chapters if c in docs])
        (tmp / "index.html").write_text(index)
        if out.exists():
            shutil.rmtree(out)
        tmp.replace(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out / "index.html"
