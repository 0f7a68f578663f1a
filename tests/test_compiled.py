"""math/compiled.py: cached machine code never outlives a change of the sources."""

from dualarm_drake.math.compiled import drop_stale_machine_code


def test_a_changed_source_drops_the_cached_machine_code(tmp_path):
    package = tmp_path / "pkg"
    (package / "math" / "__pycache__").mkdir(parents=True)
    (package / "math" / "cooperative.py").write_text("x = 1\n")
    (package / "systems").mkdir()
    (package / "systems" / "clik_law.py").write_text("y = 2\n")
    drop_stale_machine_code(package)
    planted = package / "math" / "__pycache__" / "law-1.py311.nbi"
    planted.write_bytes(b"machine code")
    drop_stale_machine_code(package)  # same sources: the cache is kept
    assert planted.exists()
    (package / "math" / "cooperative.py").write_text("x = 3\n")  # another module than the cached law's
    drop_stale_machine_code(package)
    assert not planted.exists()
