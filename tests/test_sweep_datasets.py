"""`pidjax sweep` as a new user meets it: log-spaced F0, --plot, a table that
says what it shows, and datasets that explain themselves (CF attributes, the
scenes' physical constants) whichever path made them."""

import json

import diffrax
import numpy as np
import pytest
import xarray as xr
from PIL import Image

import pidjax
from pidjax._sweep import _paper_layout
from pidjax.cli import _amplitudes, main

# Table 1 and Table 3 of the paper: M = 20 kg, K = 8e4 N/m, C = 25.30 N s/m;
# one granule of 1.2 kg, R = 33.2 mm, d0 = 0.4 mm, container 2R + 2 d0.
M, K, C = 20.0, 8e4, 25.30
R1, M1, D0_1 = 33.2e-3, 1.2, 0.4e-3


def test_F0_range_is_log_spaced_with_both_ends():
    f = np.array(_amplitudes("10:1e4:20"))
    assert f.size == 20 and f[0] == 10.0 and f[-1] == 1e4
    # Evenly spaced in log: every ratio is the 19th root of 1e4 / 10.
    np.testing.assert_allclose(f[1:] / f[:-1], 1e3 ** (1 / 19), rtol=1e-11)
    assert _amplitudes("10:1e4:4") == [10.0, 100.0, 1000.0, 10000.0]  # no 999.999...
    assert _amplitudes("100,1e3,5e3") == [100.0, 1000.0, 5000.0]  # the comma list


@pytest.mark.parametrize("value", ["10:1e4", "10:1e4:x", "10:-1:3", "0:1e3:5", "1,x"])
def test_bad_F0_exits_2_with_one_line(value, capsys):
    with pytest.raises(SystemExit) as e:
        main(["sweep", "--F0", value, "--out", "never_written"])
    err = capsys.readouterr().err
    assert e.value.code == 2
    assert len(err.strip().splitlines()) == 1 and "--F0" in err, err


def test_sweep_help_documents_the_range(capsys):
    with pytest.raises(SystemExit):
        main(["sweep", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    for part in ("START:STOP:COUNT", "numpy.geomspace", "10:1e4:20", "--plot"):
        assert part in text, part


def test_sweep_plot_and_table_of_mean_and_se(tmp_path, capsys):
    # The PID-less PS is linear: bandwidth C/M at every F0, identical members.
    png = tmp_path / "tb.png"
    argv = ["sweep", "--granules", "0", "--F0", "100:1e3:2", "--t-end", "10",
            "--ensemble", "2", "--out", str(tmp_path / "s"),
            "--plot", str(png)]  # fmt: skip
    assert main(argv) == 0
    out = capsys.readouterr().out
    head = next(line for line in out.splitlines() if line.startswith("bandwidth_ps"))
    assert "[rad/s]" in head and "mean +- standard error" in head and "2 members" in head
    rows = {line.split()[0]: line.split() for line in out.splitlines()[-2:]}
    assert set(rows) == {"100", "1000"}
    for cells in rows.values():  # "F0  mean  +-  se"
        assert float(cells[1]) == pytest.approx(C / M, rel=1e-3)
        assert cells[2] == "+-" and float(cells[3]) < 1e-9
    with Image.open(png) as im:
        assert im.size[0] >= 1500 and im.info["dpi"][0] >= 149  # paper resolution
    assert json.loads(json.dumps(str(png)))  # the path is printed in the summary
    assert f"plot = {png}" in out


def _plain(attrs):
    return {k: np.asarray(v).tolist() for k, v in attrs.items()}


def _open(path):
    with xr.open_dataset(path, engine="h5netcdf") as ds:
        return ds.load()


@pytest.fixture(scope="module")
def both_paths(tmp_path_factory):
    root = tmp_path_factory.mktemp("paths")
    scenes = [pidjax.paper_scene(1, c) for c in (1, 2)]
    pidjax.sweep(scenes, [100.0], t_end=0.2, out=root / "api", progress=False)
    argv = ["sweep", "--granules", "1", "--configs", "1,2", "--F0", "100",
            "--t-end", "0.2", "--out", str(root / "cli"), "--json"]  # fmt: skip
    assert main(argv) == 0
    return _open(root / "api" / "sweep.nc"), _open(root / "cli" / "sweep.nc")


def test_datasets_carry_units_and_long_names(both_paths):
    for ds in both_paths:
        for name in ds.variables:
            attrs = ds[name].attrs
            assert attrs.get("long_name"), name
            if ds[name].dtype.kind not in "OUS":  # strings (label) have no unit
                assert "units" in attrs, name
        for name, unit in (("E_in", "J"), ("max_overlap", "m"), ("F0_lane", "N"),
                           ("max_impact_speed", "m/s"), ("bandwidth_ps_mean", "rad/s"),
                           ("r_pid", "%"), ("F0", "N"), ("d0", "m")):  # fmt: skip
            assert ds[name].attrs["units"] == unit, name
        # The result codes name themselves, with diffrax's own names.
        res = ds["result"]
        values, meanings = (
            list(res.attrs["flag_values"]),
            res.attrs["flag_meanings"].split(),
        )
        assert len(values) == len(meanings)
        for name, item in diffrax.RESULTS._name_to_item.items():
            assert meanings[values.index(int(item._value))] == name
        assert meanings[values.index(pidjax.INVALID_INPUT)] == "invalid_input"
        assert res.dtype.kind == "i" and np.all(res.values == 0)
        assert ds.attrs["Conventions"].startswith("CF-")
        assert pidjax.__version__ in ds.attrs["source"]


def test_datasets_record_the_scenes_physics(both_paths):
    for ds in both_paths:
        assert ds["config"].values.tolist() == [1, 2]
        assert ds["label"].values.tolist() == ["Config 1", "Config 2"]
        np.testing.assert_allclose(ds["d0"].values, D0_1, rtol=1e-12)
        np.testing.assert_allclose(ds["granule_radius"].values, R1, rtol=1e-12)
        np.testing.assert_allclose(ds["granule_mass"].values, M1, rtol=1e-12)
        np.testing.assert_allclose(ds["container_length"].values, 2 * R1 + 2 * D0_1)
        # Config 1 centred, Config 2 against the right wall (gaps 2 d0 | 0).
        granules = json.loads(ds.attrs["granules"])
        assert [g["positions"] for g in granules] == [
            [pytest.approx(R1 + D0_1, rel=1e-12)],
            [pytest.approx(R1 + 2 * D0_1, rel=1e-12)],
        ]
        assert granules[0]["radii"] == [pytest.approx(R1)] and ds.attrs["n_granules"] == 1
        assert set(ds.sizes) == {"scene", "F0", "member"}  # no granule axis
        np.testing.assert_allclose(ds["ps_mass"].values, M - M1, rtol=1e-12)
        np.testing.assert_allclose(ds["ps_stiffness"].values, K)
        np.testing.assert_allclose(ds["ps_damping"].values, C)
        for key in ("t0", "solver", "envelope", "mode", "t_end", "fs", "tol"):
            assert key in ds.attrs, key


def test_datasets_agree_whichever_path_made_them(both_paths):
    api, cli = both_paths
    assert sorted(api.coords) == sorted(cli.coords)
    assert sorted(api.data_vars) == sorted(cli.data_vars)
    for name in api.coords:
        assert _plain(api[name].attrs) == _plain(cli[name].attrs), name
        if api[name].dtype.kind in "OUS":
            assert api[name].values.tolist() == cli[name].values.tolist(), name
        else:
            np.testing.assert_allclose(api[name].values, cli[name].values, err_msg=name)
    for name in api.data_vars:
        assert _plain(api[name].attrs) == _plain(cli[name].attrs), name
    volatile = {"history", "wall_time_s"}
    assert {k: v for k, v in api.attrs.items() if k not in volatile} == {
        k: v for k, v in cli.attrs.items() if k not in volatile
    }
    assert "pidjax.sweep(2 scenes, F0=[100]" in api.attrs["history"]
    assert "pidjax sweep --granules 1 --configs 1,2 --F0 100" in cli.attrs["history"]


@pytest.mark.parametrize(
    "n, config, kw",
    [(1, 3, {}), (1, 2, {"d0": 1.3e-3}), (2, 4, {}), (2, 6, {"d0": 2e-3}),
     (3, 1, {}), (5, 1, {"dv": 20e-3}), (8, 1, {"d0": 3e-3, "dv": 10e-3})],
)  # fmt: skip
def test_paper_layout_is_recognised(n, config, kw):
    # Table 3 / Table 4 defaults where not given.
    d0 = kw.get("d0", {1: 0.4e-3, 2: 6e-3, 3: 7e-3, 5: 7e-3, 8: 5e-3}[n])
    dv = kw.get("dv", {3: 11.4e-3, 5: 29.9e-3, 8: 22.6e-3}.get(n))
    got = _paper_layout(pidjax.paper_scene(n, config, **kw))
    assert got[0] == config and got[1] == pytest.approx(d0, rel=1e-12)
    assert (got[2] is None) == (dv is None)
    if dv is not None:
        assert got[2] == pytest.approx(dv, rel=1e-12)


def test_custom_layout_is_no_paper_layout():
    # One paper-sized granule off-centre by a quarter of d0: no Config.
    scene = pidjax.custom_scene([R1 + 0.5 * D0_1], R1, M1, 2 * R1 + 2 * D0_1)
    assert _paper_layout(scene) is None


class _Terminal:
    def __init__(self, tty):
        self.tty = tty

    def isatty(self):
        return self.tty


def test_progress_shows_on_a_terminal_only_unless_forced(monkeypatch, capsys):
    from pidjax._labels import want_progress

    for tty in (True, False):
        monkeypatch.setattr("sys.stderr", _Terminal(tty))
        assert want_progress(None) is tty
        assert want_progress(True) is True and want_progress(False) is False
    monkeypatch.undo()
    scene = pidjax.paper_scene(0)
    pidjax.sweep(scene, [100.0], t_end=0.2)  # pytest's stderr is no terminal
    assert "lane" not in capsys.readouterr().err
    pidjax.sweep(scene, [100.0], t_end=0.2, progress=True)
    assert "lane" in capsys.readouterr().err


def test_sweep_ensembles_default_to_the_plateau_size():
    """A sweep's members, in Python and on the command line, are jittered by
    the ensemble default (a relative 1e-4, on the plateau), not by a size
    far below it that samples only the late tail of the trajectory."""
    import inspect

    from pidjax._ensemble import DEFAULT_SIZE
    from pidjax.cli import build_parser

    assert DEFAULT_SIZE["F0"] == 1e-4
    assert inspect.signature(pidjax.sweep).parameters["scale"].default == 1e-4
    argv = ["sweep", "--granules", "1", "--F0", "100", "--out", "study"]
    args = build_parser().parse_args(argv)
    assert args.scale == 1e-4
