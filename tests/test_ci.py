"""CI runs exactly the README's test command, which starts by installing the OS tools the tests need."""
import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _readme_test_command() -> str:
    readme = (ROOT / "README.md").read_text()
    block = re.search(r"```sh\n# set up and run the test suite \(this is exactly what \.ci/run does\).*?\n```", readme,
                      re.S)
    assert block, "README: the test-suite block is missing"
    lines = [ln for ln in block.group(0).splitlines()[1:-1] if not ln.startswith("#")]
    assert len(lines) == 1, lines
    return lines[0]


def test_ci_runs_exactly_the_readme_test_command():
    cmd = _readme_test_command()
    assert cmd.startswith("bash .ci/install-os-packages && ")
    run = [ln for ln in (ROOT / ".ci" / "run").read_text().splitlines() if ln and not ln.startswith(("#", "set ", "cd "))]
    assert run == [cmd]


def test_install_script_is_valid_bash_and_lists_the_tools():
    script = ROOT / ".ci" / "install-os-packages"
    subprocess.run(["bash", "-n", str(script)], check=True)
    text = script.read_text()
    assert "set -euo pipefail" in text
    listed = re.search(r"^PACKAGES=\((.*?)^\)", text, re.S | re.M).group(1)
    names = [ln.split("#")[0].strip() for ln in listed.splitlines() if ln.split("#")[0].strip()]
    assert {"cppcheck", "clang"} <= set(names)
    for ln in listed.splitlines():  # one package a line, each with what needs it
        if ln.split("#")[0].strip():
            assert "#" in ln and ln.split("#", 1)[1].strip(), ln


def test_require_tool_skips_a_missing_tool_and_fails_under_ci(monkeypatch):
    import pytest

    from conftest import require_tool

    missing = "safegen-no-such-tool"
    monkeypatch.delenv("CI", raising=False)
    with pytest.raises(pytest.skip.Exception):
        require_tool(missing)
    monkeypatch.setenv("CI", "true")
    with pytest.raises(pytest.fail.Exception):
        require_tool(missing)
    assert Path(require_tool("sh")).is_absolute()
