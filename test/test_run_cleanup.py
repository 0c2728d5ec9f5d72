"""formation-run leaves nothing behind in the temporary directory: the node logs and parameter
files of a run go into its bag (``<bag>/logs``) and the work folder is removed."""

from __future__ import annotations

from dds_util import formation_run, private_env


def test_a_run_removes_its_work_folder_and_keeps_the_logs_in_the_bag(tmp_path):
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    result = formation_run("v_shape", "--t-end", "0.05", "--no-markers", "--bag-dir",
                           str(tmp_path / "bags"), "--name", "clean",
                           env=private_env(TMPDIR=str(tmp)))
    assert result.returncode == 0, result.stdout + result.stderr
    assert [p.name for p in tmp.iterdir() if p.name.startswith("formation_run_")] == []
    logs = tmp_path / "bags" / "clean" / "logs"
    assert (logs / "world.log").is_file() and (logs / "world.yaml").is_file()
