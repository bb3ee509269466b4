"""The numba cache guard: a change in any compiled source clears the cached machine code."""

from __future__ import annotations

from pathlib import Path

from controller.jitcache import cached_files, invalidate_if_stale, sources_digest


def _tree(root: Path) -> Path:
    law = root / "controller" / "law"
    (law / "__pycache__").mkdir(parents=True)
    (root / "server" / "insight" / "__pycache__").mkdir(parents=True)
    (law / "fast2dof.py").write_text("CAP_BAND = 0.5\n")
    (root / "controller" / "sim").mkdir()
    (root / "controller" / "sim" / "loop.py").write_text("def run_loop(): ...\n")
    return law


def _cache(root: Path) -> list[Path]:
    files = [
        root / "controller" / "law" / "__pycache__" / "fast2dof.step2-345.py311.1.nbc",
        root / "controller" / "law" / "__pycache__" / "fast2dof.step2-345.py311.nbi",
        root / "server" / "insight" / "__pycache__" / "whatif._kernel-10.py311.1.nbc",
    ]
    for f in files:
        f.write_bytes(b"machine code")
    return files


def test_a_changed_callee_clears_every_cached_function(tmp_path: Path) -> None:
    law = _tree(tmp_path)
    assert invalidate_if_stale(tmp_path) is True  # first run: no stamp yet
    files = _cache(tmp_path)
    assert invalidate_if_stale(tmp_path) is False  # unchanged sources keep the cache
    assert all(f.exists() for f in files)
    (law / "fast2dof.py").write_text("CAP_BAND = 0.25\n")  # only the callee changes
    assert invalidate_if_stale(tmp_path) is True
    assert not any(f.exists() for f in files)
    assert cached_files(tmp_path) == []


def test_digest_follows_contents_and_names(tmp_path: Path) -> None:
    law = _tree(tmp_path)
    before = sources_digest(tmp_path)
    (law / "new.py").write_text("")
    added = sources_digest(tmp_path)
    assert added != before
    (law / "new.py").rename(law / "other.py")
    assert sources_digest(tmp_path) != added


def test_the_project_stamp_matches_its_sources() -> None:
    import controller  # noqa: F401  (the import runs the guard)
    from controller.jitcache import ROOT, STAMP_NAME

    stamp = ROOT / "controller" / "__pycache__" / STAMP_NAME
    assert stamp.read_text().strip() == sources_digest()
