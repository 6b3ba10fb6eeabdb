"""Command line: check summary, run outputs, refusal to overwrite, unwritable output."""
from helpers import ROOT, run_cli

SMALL = """
[time]
steps = 20
courant = 0.5
[[materials]]
name = "steel"
density = 7800.0
young = 210e9
poisson = 0.3
[[blocks]]
kind = "grid"
material = "steel"
x = [0.0, 0.01]
y = [0.0, 0.01]
cell = 0.001
[[boundaries]]
side = "top"
type = "velocity"
vy = -1.0
[[sensors]]
name = "a"
x = 0.005
y = 0.005
[output]
dir = "out"
"""


def test_check_prints_sizes_and_cost():
    res = run_cli(["check", f"{ROOT}/jobs/lamb_grid.toml", "--ranks", "2"])
    assert res.returncode == 0, res.stderr
    out = res.stdout
    for needle in ("300 x 200 zones", "time step", "steps", "memory", "zone-steps/s",
                   "measured on this machine", "on 2 rank(s)"):
        assert needle in out, (needle, out)


def test_run_writes_cf_netcdf(tmp_path):
    import xarray as xr

    (tmp_path / "job.toml").write_text(SMALL)
    res = run_cli(["run", "job.toml"], cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    with xr.open_dataset(tmp_path / "out" / "sensors.nc") as ds:
        assert ds.sizes["time"] == 20 and ds.sizes["sensor"] == 1
        assert ds.vx.attrs["units"] == "m s-1" and ds.pressure.attrs["units"] == "Pa"
        assert ds.time.attrs["units"] == "s" and ds.attrs["Conventions"] == "CF-1.8"
        assert "courant = 0.5" in ds.attrs["job_text"]
    assert (tmp_path / "out" / "summary.json").exists()
    from hpc_mca.analysis import open_run
    run = open_run(tmp_path / "out")
    assert run.sensors.vy.sel(sensor="a").sizes["time"] == 20
    assert run.summary["steps"] == 20 and "courant" in run.job_text


def test_existing_run_is_not_overwritten(tmp_path):
    (tmp_path / "job.toml").write_text(SMALL)
    assert run_cli(["run", "job.toml"], cwd=tmp_path).returncode == 0
    before = (tmp_path / "out" / "sensors.nc").read_bytes()
    res = run_cli(["run", "job.toml"], cwd=tmp_path)
    assert res.returncode == 2
    assert res.stderr.strip().startswith("error: output.dir 'out' already holds a run")
    assert (tmp_path / "out" / "sensors.nc").read_bytes() == before
    assert run_cli(["run", "job.toml", "--overwrite"], cwd=tmp_path).returncode == 0


def test_unwritable_output_dir(tmp_path):
    # a path below a regular file cannot be created, even by root (CI runs as root, so a
    # chmod-based read-only directory would not test anything there)
    (tmp_path / "job.toml").write_text(SMALL)
    (tmp_path / "plainfile").write_text("x")
    res = run_cli(["run", "job.toml", "--out", str(tmp_path / "plainfile" / "x")],
                  cwd=tmp_path)
    assert res.returncode == 2 and "not writable" in res.stderr, res.stderr
    assert len(res.stderr.strip().splitlines()) == 1


def test_bad_command_line_is_one_line():
    res = run_cli(["run", "--steps", "zero"])
    assert res.returncode == 2
    assert len(res.stderr.strip().splitlines()) == 1 and res.stderr.startswith("error:")


def test_snapshots_open_in_xarray(tmp_path):
    import xarray as xr

    job = SMALL.replace('[output]\ndir = "out"', '[output]\ndir = "out"\nsnapshot_times = [0.0, 1e-6]')
    (tmp_path / "job.toml").write_text(job)
    res = run_cli(["run", "job.toml"], cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    snaps = sorted((tmp_path / "out" / "snapshots").glob("snap_*.nc"))
    assert len(snaps) == 2
    with xr.open_dataset(snaps[-1]) as ds:
        assert ds.grid0_vx.shape == (11, 11) and ds.grid0_stress_intensity.shape == (10, 10)
        assert ds.grid0_x.attrs["units"] == "m" and ds.attrs["step"] > 0
        assert float(ds.grid0_vy[5, 10]) < 0          # the top is pushed down at 1 m/s
