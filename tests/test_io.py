"""Column files: npz and LAMMPS data round trips are exact; bad files are clear errors."""

import json

import numpy as np
import pytest

import jaxwave as jw
from jaxwave.cli import main as cli
from jaxwave.column import Column, chain_column, lattice_bed, piston_layer
from jaxwave.pulse_drive import shear_layer
from jaxwave.io import read_column, read_lammps_data, save_column, write_lammps_data, write_lammps_dump


@pytest.fixture
def column():
    pos, _, rad = lattice_bed(height=0.3, seed=3)
    layer, rp = piston_layer(float(np.max(pos[:, 1] + rad)), 0.01, 0.15)
    return Column(position=np.concatenate([pos, layer]), radius=np.r_[rad, rp],
                  group=np.r_[np.zeros(len(rad), int), np.ones(len(rp), int)], width=0.15,
                  confining_pressure=1000.0, wall_pressure=998.7, piston_pressure=1001.2,
                  packing_fraction=0.6412, bed_height=0.29, coordination=5.1, residual_force=1e-4,
                  material=jw.Material(2.1e10, 0.25, 3200.0), seed=3, info={"seconds": 1.0})


def test_npz_round_trip_is_exact(column, tmp_path):
    back = read_column(save_column(column, tmp_path / "c.npz"))
    for name in ("position", "radius", "group"):
        np.testing.assert_array_equal(getattr(back, name), getattr(column, name))
    for name in ("width", "confining_pressure", "wall_pressure", "piston_pressure", "packing_fraction",
                 "bed_height", "coordination", "residual_force", "seed"):
        assert getattr(back, name) == getattr(column, name)
    assert back.material == column.material and back.info == column.info


def test_lammps_data_round_trip_is_exact(column, tmp_path):
    path = write_lammps_data(column, tmp_path / "c.data")
    text = path.read_text()
    assert "Atoms # sphere" in text and f"{column.n_particles} atoms" in text and "2 atom types" in text
    with pytest.raises(ValueError, match="the piston carries no load"):     # it sits 1e-4 m above the bed
        read_lammps_data(path)
    back = read_lammps_data(path, confining_pressure=1000.0)
    np.testing.assert_array_equal(back.position, column.position)
    np.testing.assert_array_equal(back.radius, column.radius)
    np.testing.assert_array_equal(back.group, column.group)
    assert back.width == column.width and back.material.density == column.material.density


def test_lammps_dump_has_the_fields_ovito_reads(column, tmp_path):
    frames = np.stack([column.position, column.position + 1e-3])
    path = write_lammps_dump(tmp_path / "c.dump", frames, column.radius, group=column.group, width=0.15,
                             timesteps=[0, 4])
    lines = path.read_text().splitlines()
    assert lines[0] == "ITEM: TIMESTEP" and lines[1] == "0"
    assert lines.count("ITEM: ATOMS id type radius x y z vx vy vz") == 2
    assert lines[3] == str(column.n_particles) and lines[4] == "ITEM: BOX BOUNDS pp ff pp"
    first = lines[9].split()
    assert int(first[1]) == 1 and float(first[2]) == column.radius[0] and float(first[4]) == column.position[0, 1]


def test_corrupt_truncated_and_wrong_version_files_are_clear_errors(column, tmp_path):
    good = save_column(column, tmp_path / "c.npz")
    data = good.read_bytes()
    (tmp_path / "trunc.npz").write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match="not a readable jaxwave column"):
        read_column(tmp_path / "trunc.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip file at all")
    with pytest.raises(ValueError, match="not a readable jaxwave column"):
        read_column(tmp_path / "junk.npz")
    fields = dict(np.load(good))
    fields["format_version"] = np.array(99)
    np.savez(tmp_path / "v99.npz", **fields)
    with pytest.raises(ValueError, match="format version 99; this jaxwave reads version 1"):
        read_column(tmp_path / "v99.npz")
    del fields["format_version"]
    np.savez(tmp_path / "nover.npz", **fields)
    with pytest.raises(ValueError, match="no format_version"):
        read_column(tmp_path / "nover.npz")


@pytest.mark.parametrize("material, message", [
    (dict(youngs_modulus=2.1e10, poisson_ratio=0.25), r"the material has no density \(a column's material needs "
                                                      r"youngs_modulus, poisson_ratio, density\)$"),
    (dict(youngs_modulus=2.1e10, poisson_ratio=0.25, density=3200.0, stiffness=1.0),
     r"the material has the unknown field\(s\) stiffness; Material's fields are youngs_modulus, "),
    (dict(youngs_modulus=2.1e10, poisson_ratio=0.7, density=3200.0),
     r"material: poisson_ratio must be in \(-1, 0.5\), got 0.7$"),
    ("E=2.1e10", r"the material is not JSON \(Expecting value: line 1 column 1 \(char 0\)\): 'E=2.1e10'$"),
    ([2.1e10, 0.25, 3200.0], r"the material must be a JSON object of Material fields, got '\[21000000000.0, 0.25, "
                             r"3200.0\]'$"),
])
def test_an_npz_with_a_bad_material_is_refused_naming_the_field(column, tmp_path, material, message):
    fields = dict(np.load(save_column(column, tmp_path / "c.npz")))
    fields["material"] = material if isinstance(material, str) else json.dumps(material)
    np.savez(tmp_path / "bad.npz", **fields)
    with pytest.raises(ValueError, match=r"bad.npz: " + message):
        read_column(tmp_path / "bad.npz")


def test_an_npz_without_bed_height_is_refused_at_load_in_one_line(column, tmp_path, capsys):
    fields = dict(np.load(save_column(column, tmp_path / "c.npz")))
    del fields["bed_height"]
    np.savez(tmp_path / "nobed.npz", **fields)
    with pytest.raises(ValueError, match=r"nobed.npz: missing fields \['bed_height'\]"):
        read_column(tmp_path / "nobed.npz")
    np.savez(tmp_path / "nanbed.npz", **{**fields, "bed_height": np.array(np.nan)})
    with pytest.raises(ValueError, match=r"nanbed.npz: bed_height must be > 0 m and finite, got nan"):
        read_column(tmp_path / "nanbed.npz")
    material = json.loads(str(fields["material"]))
    del material["density"]
    np.savez(tmp_path / "nodensity.npz", **{**fields, "bed_height": np.array(0.29), "material": json.dumps(material)})
    with pytest.raises(SystemExit) as stop:
        cli(["info", str(tmp_path / "nodensity.npz")])
    err = capsys.readouterr().err
    assert stop.value.code == 2 and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert err.strip().endswith("nodensity.npz: the material has no density (a column's material needs "
                                "youngs_modulus, poisson_ratio, density)")


def test_lammps_data_without_radii_or_truncated_is_a_clear_error(column, tmp_path):
    path = write_lammps_data(column, tmp_path / "c.data")
    lines = path.read_text().splitlines()
    atomic = [l.replace("Atoms # sphere", "Atoms # atomic") for l in lines]
    (tmp_path / "atomic.data").write_text("\n".join(atomic))
    with pytest.raises(ValueError, match="needs atom_style sphere"):
        read_lammps_data(tmp_path / "atomic.data")
    start = lines.index("Atoms # sphere") + 2
    no_radii = lines[:start] + [" ".join(l.split()[:2] + l.split()[4:]) for l in lines[start:]]
    (tmp_path / "noradii.data").write_text("\n".join(l.replace("Atoms # sphere", "Atoms") for l in no_radii))
    with pytest.raises(ValueError, match="a data file without radii"):
        read_lammps_data(tmp_path / "noradii.data")
    (tmp_path / "short.data").write_text("\n".join(lines[: start + 10]))
    with pytest.raises(ValueError, match="truncated"):
        read_lammps_data(tmp_path / "short.data")


@pytest.mark.lammps
def test_a_lammps_written_data_file_is_measured_as_it_loads_and_pulses(lammps, tmp_path):
    """LAMMPS reads and rewrites (``write_data``) a column of Hertz chains that
    carry exactly P_c = 1 kPa (closed form); loading it measures that."""
    chains = chain_column(1000.0, n_layers=60)
    lmp = lammps(cmdargs=["-log", "none", "-screen", "none"])
    lmp.commands_string(f"""
units si
atom_style sphere
boundary p f p
read_data {write_lammps_data(chains, tmp_path / "ours.data")}
write_data {tmp_path / "lammps.data"}
""")
    lmp.close()
    assert "via write_data" in (tmp_path / "lammps.data").read_text().splitlines()[0]
    column = jw.load_column(tmp_path / "lammps.data")
    assert column.piston_pressure == pytest.approx(1000.0, rel=1e-6)
    assert column.wall_pressure == pytest.approx(1000.0, rel=1e-6)
    assert column.confining_pressure == column.piston_pressure
    assert column.info["confining_pressure_source"] == "measured piston pressure"
    piston = column.group == 1
    assert column.bed_height == np.min(column.position[piston, 1] - column.radius[piston])
    r, width = 0.01, 3 * 2.2 * 0.01
    assert column.packing_fraction == pytest.approx(540 * 4 / 3 * np.pi * r**3 / (width**2 * column.bed_height))
    assert column.coordination == pytest.approx(2 * 59 / 60)      # a chain of 60: 59 grain-grain contacts
    assert column.residual_force < 1e-6
    given = jw.load_column(tmp_path / "lammps.data", confining_pressure=500.0)
    assert given.confining_pressure == 500.0 and given.info["confining_pressure_source"] == "argument"
    loaded, written = (jw.pulse(c, "P", amplitude=1e-5, duration=2e-3, n_bins=20) for c in (column, chains))
    assert np.isfinite(loaded.arrival_times()).sum() >= 6
    np.testing.assert_allclose(loaded.arrival_times(), written.arrival_times())
    assert shear_layer(column).sum() == 2 * 9              # an S pulse drives two grains under each piston sphere
    with pytest.raises(ValueError, match=r"piston_type = 3 has no atoms: name the type of the piston spheres, "
                                         r"e.g. load_column\(path, piston_type=2\)"):
        jw.load_column(tmp_path / "lammps.data", piston_type=3)
