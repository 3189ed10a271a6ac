"""The docs: the site builds strictly (every link resolves, every generated table comes from the code), the
README stays a newcomer's page, and nothing refers to documents the repository does not hold."""

import re
import shutil
import subprocess
import sys

from conftest import ROOT


def test_the_site_builds_strictly(tmp_path):
    mkdocs = shutil.which("mkdocs") or f"{sys.executable} -m mkdocs"
    proc = subprocess.run([*mkdocs.split(), "build", "--strict", "-q", "-d", str(tmp_path / "site")], cwd=ROOT,
                          capture_output=True, text=True, timeout=300, env={"NO_MKDOCS_2_WARNING": "1",
                                                                             **__import__("os").environ})
    assert proc.returncode == 0, proc.stdout + proc.stderr
    scenario = (tmp_path / "site" / "reference" / "scenario" / "index.html").read_text()
    # the generated reference holds every key of the models, with its description
    from etswarm.scenario.model import GainsModel, TriggerModel

    for model in (TriggerModel, GainsModel):
        for name, field in model.model_fields.items():
            assert f"<code>{field.alias or name}</code>" in scenario, name
    assert "k_o, the observer" in scenario
    api = (tmp_path / "site" / "reference" / "api" / "index.html").read_text()
    assert "etswarm.app.api.simulate" in api and "record_every" in api
    arch = (tmp_path / "site" / "architecture" / "index.html").read_text()
    import etswarm

    for pkg in ("maths", "network", "scenario", "engine", "wire", "outputs", "app", "runtime"):
        assert f"etswarm.{pkg}" in arch and (ROOT / "etswarm" / pkg / "__init__.py").exists()


def test_the_readme_is_a_newcomers_page():
    text = (ROOT / "README.md").read_text()
    lines = text.splitlines()
    assert len(lines) <= 200
    first = re.search(r"```bash\n(.*?)\n```", text, re.S).group(1).splitlines()
    assert first == ["pip install -e '.[dev]' && etswarm simulate thesis", "pytest"]
    for link in re.findall(r"\]\(([^)#]+)\)", text):  # every file it shows or names is there
        assert (ROOT / link).exists(), link
    assert (ROOT / "LICENSE").exists() and (ROOT / "CITATION.cff").exists()


def test_nothing_refers_to_documents_the_repository_does_not_hold():
    for path in [ROOT / "README.md", *(ROOT / "docs").rglob("*.md"), *(ROOT / "etswarm").rglob("*.py")]:
        text = path.read_text()
        assert not re.search(r"SPEC\s*§|SPEC\.md|STYLE\.md|\.\./shared", text), path
