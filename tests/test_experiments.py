"""The experiment scripts run end to end in their quick mode and write what they promise."""

import json

from experiments import run_all


def test_run_all_quick(tmp_path):
    run_all.main(["--quick", "--out", str(tmp_path)])
    summary = (tmp_path / "SUMMARY.md").read_text()
    assert "## helix" in summary
    helix = json.loads((tmp_path / "helix" / "helix.json").read_text())
    for run in helix["runs"].values():
        assert run["initial_arcs"] == 10 and run["final_arcs"] >= 10
        assert run["history"][0]["event"] == "start"
    for png in ["helix_snapshots.png", "helix_error.png"]:
        assert (tmp_path / "helix" / png).stat().st_size > 10_000
