"""The distribution ships models/, validation/ and paper_figures/ inside btlt_ppl, checked from outside the checkout."""

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
IMPORTS = "import btlt_ppl.models.normal_gamma, btlt_ppl.validation.conjugacy, btlt_ppl.paper_figures"


def run_python(code: str, cwd: Path) -> subprocess.CompletedProcess:
    # -P keeps cwd off sys.path, as for an installed script.
    return subprocess.run([sys.executable, "-P", "-c", code], cwd=cwd, capture_output=True, text=True)


@pytest.fixture(scope="module")
def wheel(tmp_path_factory):
    """A wheel built from a copy of the checkout (building in place would write build/ into it)."""
    tmp = tmp_path_factory.mktemp("wheel")
    source = tmp / "source"
    generated = shutil.ignore_patterns(
        ".git", ".venv", ".jax_cache", ".hypothesis", ".pytest_cache", "build", "dist", "*.egg-info", "__pycache__"
    )

    def ignore(folder, names):
        # The report folder a run writes at the top, not the btlt_ppl.report package.
        top = {"report"} if Path(folder) == ROOT else set()
        return generated(folder, names) | (top & set(names))

    shutil.copytree(ROOT, source, ignore=ignore, symlinks=True)
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(tmp / "dist"), str(source)],
        check=True, capture_output=True,
    )
    (path,) = (tmp / "dist").glob("btlt_ppl-*.whl")
    return path


def test_wheel_maps_the_top_level_folders_into_btlt_ppl(wheel):
    names = zipfile.ZipFile(wheel).namelist()
    for module in ("btlt_ppl/models/normal_gamma.py", "btlt_ppl/validation/conjugacy.py",
                   "btlt_ppl/validation/results.py", "btlt_ppl/paper_figures/__init__.py",
                   "btlt_ppl/inference/localizer.py", "btlt_ppl/learning/rollout.py", "btlt_ppl/report/html.py"):
        assert module in names
    assert not [n for n in names if n.split("/")[0] in ("models", "validation", "paper_figures", "tests")]
    entry_points = next(n for n in names if n.endswith("entry_points.txt"))
    assert "btlt = btlt_ppl.cli:app" in zipfile.ZipFile(wheel).read(entry_points).decode()


def test_installed_wheel_imports_from_outside_the_checkout(wheel, tmp_path):
    site = tmp_path / "site"
    subprocess.run(
        [sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(site), str(wheel)],
        check=True, capture_output=True,
    )
    code = (
        f"import sys; sys.path.insert(0, {str(site)!r}); {IMPORTS}; import btlt_ppl\n"
        f"assert btlt_ppl.models.__file__.startswith({str(site)!r}), btlt_ppl.models.__file__"
    )
    result = run_python(code, tmp_path)
    assert result.returncode == 0, result.stderr


def test_editable_install_imports_subpackages_from_outside_the_checkout(tmp_path):
    code = f"{IMPORTS}; import btlt_ppl; print(btlt_ppl.models.__file__)"
    result = run_python(code, tmp_path)
    assert result.returncode == 0, result.stderr
    # btlt_ppl/models is a link to the top-level folder: the same files either way.
    assert Path(result.stdout.strip()).resolve().parent == (ROOT / "models").resolve()


def test_top_level_folders_are_not_importable_by_their_own_names(tmp_path):
    for name in ("models", "validation", "paper_figures"):
        result = run_python(f"import {name}", tmp_path)
        assert result.returncode != 0 and "ModuleNotFoundError" in result.stderr


def test_btlt_console_script_runs(tmp_path):
    script = Path(sys.executable).parent / "btlt"
    result = subprocess.run([str(script), "--help"], cwd=tmp_path, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    assert "conjugacy" in result.stdout and "report" in result.stdout
