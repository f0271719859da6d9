"""benchmarks device-check: the prepared accelerator check, run here on the CPU."""
import json

from benchmarks import device_check


def test_device_check_passes_on_the_cpu_and_reports_each_part(tmp_path, capsys):
    out = tmp_path / "check.json"
    assert device_check.main(["--device", "cpu", "--synthetic", "--out", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["ok"] and set(report["checks"]) == {"transform", "layer", "training_step"}
    assert report["checks"]["training_step"]["loss_after"] < report["checks"]["training_step"][
        "loss_cpu"]


def test_device_check_fails_when_a_tolerance_cannot_be_met(capsys):
    assert device_check.main(["--device", "cpu", "--synthetic", "--rtol", "-1"]) == 1
