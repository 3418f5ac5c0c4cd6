"""`safegen report`: the catalogue as a static HTML site, checked on disk and in a real headless browser."""
import json
import re
import subprocess

import pytest

import safegen.models as catalogue
from conftest import require_tool
from safegen import site
from safegen.cli import main
from safegen.spec import Claim

#: quick scenarios of two chapters (30 s at 1 kHz and 40 s at 10 Hz)
MODELS = ("issblf_3dof", "cbf_reach_avoid")


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    base = tmp_path_factory.mktemp("report")
    index = site.build_site(MODELS, base / "site", runs=base / "runs")
    return base, index


def _links(html_text: str, attr: str) -> list[str]:
    return re.findall(rf'{attr}="([^"#]+)"', html_text)


def test_index_and_pages_link_files_that_exist(report):
    base, index = report
    text = index.read_text()
    for name in MODELS:
        assert f'href="{name}.html"' in text
        page = index.parent / f"{name}.html"
        body = page.read_text()
        imgs = _links(body, "src")
        assert imgs and all((index.parent / src).is_file() for src in imgs), imgs
        assert all((index.parent / href).is_file() for href in _links(body, "href")), _links(body, "href")
        assert f'data-images="{len(imgs)}"' in body
    assert all((index.parent / href).is_file() for href in _links(text, "href"))


def test_claims_are_judged_against_the_run(report):
    base, index = report
    m = catalogue.load("cbf_reach_avoid")
    summary = json.loads((base / "runs" / "cbf_reach_avoid" / "c" / "summary.json").read_text())
    rows = site.claim_rows(m, summary["metrics"])
    assert [r["text"] for r in rows] == [c.text for c in m.all_claims()]
    page = (index.parent / "cbf_reach_avoid.html").read_text()
    for r in rows:
        assert ("holds" if r["holds"] else "differs") in page and r["test"] in page
    # a claim that cannot hold is reported as differing, not hidden
    assert not Claim("impossible", "collisions", "<", -1.0).holds(summary["metrics"])
    assert not Claim("missing metric", "no_such_metric").holds(summary["metrics"])


def test_a_current_run_is_reused_and_a_changed_one_is_not(report, tmp_path):
    base, _ = report
    m = catalogue.load("cbf_reach_avoid")
    run_dir, summary, reused = site.run_for(m, base / "runs")
    assert reused and site.reusable(m, summary, m.resolve())
    stale = dict(summary, code="0" * 16)
    assert not site.reusable(m, stale, m.resolve())
    assert not site.reusable(m, summary, m.resolve({"duration": 20.0}))


def test_unknown_model_is_refused_and_nothing_written(tmp_path, capsys):
    out = tmp_path / "site"
    assert main(["report", "no_such_model", "--out", str(out)]) == 2
    assert not out.exists() and "no_such_model" in capsys.readouterr().err


def test_every_page_and_image_loads_in_a_headless_browser(report):
    chromium = require_tool("chromium")
    _, index = report
    pages = [index] + [index.parent / f"{n}.html" for n in MODELS]
    for page in pages:
        proc = subprocess.run([chromium, "--headless", "--no-sandbox", "--disable-gpu", "--virtual-time-budget=10000",
                               "--dump-dom", page.resolve().as_uri()], capture_output=True, text=True, timeout=120)
        assert proc.returncode == 0, proc.stderr[-2000:]
        body = re.search(r"<body[^>]*>", proc.stdout)
        assert body, f"{page.name}: no body in the rendered DOM"
        expected = re.search(r'data-images="(\d+)"', body.group(0)).group(1)
        loaded = re.search(r'data-images-loaded="(\d+)/(\d+)"', body.group(0))
        assert loaded, f"{page.name}: the load handler did not run"
        assert loaded.group(1) == loaded.group(2) == expected, f"{page.name}: {loaded.group(0)}"


def test_every_departure_restores_a_valid_different_setting():
    import shlex

    import numpy as np

    from safegen.params import parse_assignments

    found = 0
    for name in catalogue.names():
        m = catalogue.load(name)
        defaults = m.resolve()
        for d in m.departures:
            sets = parse_assignments([a for a in shlex.split(d.restore) if a != "--set"])
            restored = m.resolve(sets)
            assert any(not np.array_equal(restored[k], defaults[k]) for k in sets), (name, d.restore)
            found += 1
    assert found >= 5


def test_model_pages_list_the_departures(tmp_path):
    index = site.build_site(["issblf_3dof"], tmp_path / "site", runs=tmp_path / "runs")
    page = (index.parent / "issblf_3dof.html").read_text()
    assert "safegen run issblf_3dof --set gbar=[120,0,0,0,120,80]" in page
