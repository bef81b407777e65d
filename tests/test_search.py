"""`bake run --max-flip`: the face-count search against a sweep measured the same way."""

import json

import numpy as np

from bake.cli.main import main


def test_max_flip_picks_within_ten_percent_of_the_smallest_count_of_a_sweep(tmp_path, torus_obj):
    from bake.search import level_error
    from bake.settings import BakeSettings

    dense = torus_obj
    settings = BakeSettings(size_px=256, samples=1)
    bound = 0.05
    assert (
        main(
            [
                "run",
                str(dense),
                "--out",
                str(tmp_path / "out"),
                "--max-flip",
                str(bound),
                "--size",
                "256",
                "--samples",
                "1",
                "--up",
                "z",  # the torus's axis
                "--quiet",
            ]
        )
        == 0
    )
    manifest = json.loads((tmp_path / "out" / "manifest.json").read_text())
    search = manifest["search"]
    chosen = search["chosen_faces"]
    assert search["reached_flip_mean"] <= bound
    # Candidates bake the maps they are measured on; the count found is baked with every map,
    # the files those of `bake run --faces` at that count, to the byte.
    assert "ao" in manifest["maps"]["baked"] and {"simplify", "unwrap"} <= set(manifest["low_poly"]["reused"])
    args = ["--size", "256", "--samples", "1", "--quiet"]
    assert main(["run", str(dense), "--out", str(tmp_path / "fresh"), "--faces", str(chosen), *args]) == 0
    files = sorted(p.name for p in (tmp_path / "fresh").iterdir())
    assert files == sorted(p.name for p in (tmp_path / "out").iterdir())
    for name in files:
        if name != "manifest.json":
            assert (tmp_path / "out" / name).read_bytes() == (tmp_path / "fresh" / name).read_bytes(), name
    # The sweep: every count from 300 to 3000 faces in 8 % steps, measured the same way.
    counts = np.unique(np.round(300 * 1.08 ** np.arange(31)).astype(int))
    passing = [
        int(c) for c in counts if level_error(dense, int(c), tmp_path / f"s{c}", settings, up="z")["flip_mean"] <= bound
    ]
    assert passing, "no count of the sweep is within the bound"
    smallest = min(passing)
    print(f"--max-flip {bound}: chose {chosen} faces; the sweep's smallest passing count is {smallest}")
    assert abs(chosen - smallest) <= 0.1 * smallest
    # Counts as integers, verdicts as booleans (they were floats: "faces": 16.0, "passes": 1.0).
    assert all(isinstance(t["target_faces"], int) and isinstance(t["passes"], bool) for t in search["tried"])
    assert all(isinstance(t["faces"], int) for t in search["tried"] if "faces" in t)


def test_the_search_shows_progress_and_its_usage_errors_are_run_s(tmp_path, torus_obj, capsys):
    import pytest

    args = ["run", str(torus_obj), "--out", str(tmp_path / "out"), "--size", "64", "--samples", "1"]
    assert main([*args, "--max-flip", "0.5", "--up", "z"]) == 0
    err = capsys.readouterr().err
    import re

    assert "bake: search: 16 faces, failed: " in err  # too coarse to bake: said, and the search goes on
    assert re.search(
        r"bake: search: [\d,]+ faces( \(for [\d,]+\))?, mean FLIP 0\.\d+, deviation \S+: within the bounds", err
    ), err
    # Each line names the faces baked, and the count tried where the simplifier stopped short of it.
    manifest = json.loads((tmp_path / "out" / "manifest.json").read_text())
    for tried in manifest["search"]["tried"]:
        if "faces" in tried:
            shown = f"{tried['faces']:,} faces"
            if tried["faces"] != tried["target_faces"]:
                shown += f" (for {tried['target_faces']:,})"
            assert f"bake: search: {shown}, mean FLIP {tried['flip_mean']:.4f}" in err, (shown, err)
    # The count found is baked again with every map: its stages show after the search's lines.
    after = err[err.rindex("bake: search: ") :].splitlines()[1:]
    assert any(line.startswith("bake: rays ") for line in after), err
    with pytest.raises(SystemExit) as stop:
        main([*args, "--max-flip", "0.05", "--faces", "100"])
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("usage: bake run ") and "drop --faces/--ratio" in err
