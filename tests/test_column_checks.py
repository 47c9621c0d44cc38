"""Columns are checked as they load: each bad file is a one-line error naming
the file, the particles (ids as in the file) and the value; the overlap scan
finds what an all-pairs computation finds."""

import numpy as np
import pytest

import jaxwave as jw
from jaxwave.cli import main as cli
from jaxwave.column import MAX_OVERLAP, check_geometry, overlaps
from jaxwave.io import save_column, write_lammps_data

from conftest import unmeasured_column


def all_pairs_overlaps(position, radius, width):
    """overlap / R_eff of every pair i < j (minimum image in x and z), by brute force."""
    dr = position[:, None] - position[None]
    dr[..., [0, 2]] -= width * np.round(dr[..., [0, 2]] / width)
    reach = radius[:, None] + radius[None]
    strain = (reach - np.linalg.norm(dr, axis=-1)) / (radius[:, None] * radius[None] / reach)
    i, j = np.triu_indices(len(radius), 1)
    return {(a, b): s for a, b, s in zip(i, j, strain[i, j])}


def test_the_overlap_scan_finds_every_touching_pair_of_a_shipped_column():
    column = jw.load_column("seed-1000Pa")
    keep = np.flatnonzero((column.position[:, 1] > column.bed_height - 0.3))   # the top and the piston layer
    position, radius = column.position[keep], column.radius[keep]
    a, b, strain = overlaps(position, radius, column.width)
    found = {(min(p, q), max(p, q)): s for p, q, s in zip(a, b, strain) if s > 0}
    expected = {key: s for key, s in all_pairs_overlaps(position, radius, column.width).items() if s > 0}
    assert found.keys() == expected.keys() and len(found) > 1000           # across the periodic faces too
    np.testing.assert_allclose([found[k] for k in expected], list(expected.values()), rtol=1e-12)
    assert 0 < max(expected.values()) < MAX_OVERLAP


def test_every_shipped_column_loads():
    for name in jw.shipped_columns():
        column = jw.load_column(name)
        assert column.n_particles > 1000 and np.isfinite(column.position).all(), name


@pytest.fixture(scope="module")
def good_file(tmp_path_factory):
    """A LAMMPS data file of the 3 x 3 chains (ids 1..N) and its lines."""
    path = write_lammps_data(unmeasured_column(n_layers=10), tmp_path_factory.mktemp("files") / "good.data")
    return path.read_text().splitlines()


def edited(good_file, tmp_path, edit) -> str:
    """A copy of the good file with ``edit(words of atom k, k)`` applied to its Atoms rows."""
    lines = list(good_file)
    first = lines.index("Atoms # sphere") + 2
    for k in range(first, first + 99):
        words = lines[k].split()
        edit(words, int(words[0]))
        lines[k] = " ".join(words)
    path = tmp_path / "bad.data"
    path.write_text("\n".join(lines) + "\n")
    return str(path)


def set_cells(changes):
    def edit(words, atom):
        for column, value in changes.get(atom, {}).items():
            words[column] = value
    return edit


@pytest.mark.parametrize("changes, message", [
    ({7: {5: "nan"}}, r"bad.data: atom 7 has the non-finite coordinate y = nan$"),
    ({4: {4: "inf"}, 5: {6: "nan"}}, r"bad.data: atom 4 has the non-finite coordinate x = inf \(2 such particles"),
    ({12: {2: "nan"}}, r"bad.data: atom 12 has the radius nan m \(radii must be > 0 and finite\)"),
    ({12: {2: "-0.02"}}, r"bad.data: atom 12 has the radius -0.01 m"),
    ({9: {0: "3"}}, r"bad.data: atom id 3 appears 2 times \(ids must be unique\)"),
    ({7: {5: "100"}}, r"bad.data: atom 7, a bed grain, has its centre at y = 100 m, above the piston's lowest point "
                      r"y = 0.2 m \(atom 91\): bed grains must lie between the wall \(y = 0\) and the piston$"),
    ({1: {5: "-0.5"}, 11: {5: "0.005"}}, r"bad.data: atom 1 has its centre at y = -0.5 m, below the wall: with radius "
                                         r"0.01 m its centre must be at y >= 0.009 m \(the wall is the plane y = 0; "
                                         r"a Hertz contact holds overlaps up to 0.1 R\) \(2 such particles in all\)$"),
])
def test_a_bad_data_file_is_refused_naming_the_atom_and_the_value(good_file, tmp_path, changes, message):
    with pytest.raises(ValueError, match=message):
        jw.load_column(edited(good_file, tmp_path, set_cells(changes)))


def test_two_grains_in_one_place_or_overlapping_too_much_are_refused(good_file, tmp_path):
    atom_3 = good_file[good_file.index("Atoms # sphere") + 4].split()
    same = set_cells({20: dict(zip((4, 5, 6), atom_3[4:7]))})
    with pytest.raises(ValueError, match=r"bad.data: atom 3 and atom 20 overlap by 4 R_eff \(centres 0 m apart\), "
                                         r"more than the 0.1 R_eff a Hertz contact holds"):
        jw.load_column(edited(good_file, tmp_path, same))
    # a chain's neighbours touch (2 r apart, R_eff = r / 2): moving atom 2 down by 0.15 r overlaps atom 1 by
    # 0.3 R_eff; by 0.015 r, 0.03 R_eff, within the limit
    y_2 = float(good_file[good_file.index("Atoms # sphere") + 3].split()[5])
    for shift, refused in ((0.003, True), (0.0003, False)):
        path = edited(good_file, tmp_path, set_cells({2: {5: repr(y_2 - shift / 2)}}))
        if refused:
            with pytest.raises(ValueError, match=r"atom 1 and atom 2 overlap by 0.3 R_eff"):
                jw.load_column(path, confining_pressure=1000.0)
        else:
            jw.load_column(path, confining_pressure=1000.0)


def test_a_bad_npz_is_refused_naming_the_particle_index(tmp_path):
    column = unmeasured_column(n_layers=10)
    position = column.position.copy()
    position[4, 2] = np.nan
    import dataclasses
    path = save_column(dataclasses.replace(column, position=position), tmp_path / "bad.npz")
    with pytest.raises(ValueError, match=r"bad.npz: particle index 4 has the non-finite coordinate z = nan"):
        jw.load_column(path)
    position[4] = position[0]
    save_column(dataclasses.replace(column, position=position), path)
    with pytest.raises(ValueError, match=r"bad.npz: particle index 0 and particle index 4 overlap by 4 R_eff"):
        jw.load_column(path)


def test_a_grain_may_press_into_the_wall_as_far_as_a_hertz_contact_holds(good_file, tmp_path):
    for y, refused in ((0.0089, True), (0.0091, False)):          # radius 0.01 m: the bound is y = 0.009 m
        path = edited(good_file, tmp_path, set_cells({1: {5: repr(y)}}))
        if refused:
            with pytest.raises(ValueError, match=r"atom 1 has its centre at y = 0.0089 m, below the wall"):
                jw.load_column(path, confining_pressure=1000.0)
        else:
            assert jw.load_column(path, confining_pressure=1000.0).position[0, 1] == y


def test_a_bad_npz_is_refused_naming_the_grain_outside_the_box(tmp_path):
    import dataclasses
    column = unmeasured_column(n_layers=10)
    for y, message in ((5.0, r"particle index 4, a bed grain, has its centre at y = 5 m, above the piston's lowest "
                             r"point y = 0.2 m \(particle index 90\)"),
                       (-1.0, r"particle index 4 has its centre at y = -1 m, below the wall")):
        position = column.position.copy()
        position[4, 1] = y
        path = save_column(dataclasses.replace(column, position=position), tmp_path / "outside.npz")
        with pytest.raises(ValueError, match=message):
            jw.load_column(path)


def test_info_refuses_a_grain_below_the_wall_before_measuring_a_pressure(good_file, tmp_path, capsys):
    with pytest.raises(SystemExit) as stop:
        cli(["info", edited(good_file, tmp_path, set_cells({1: {5: "-0.02"}}))])
    out, err = capsys.readouterr()
    assert stop.value.code == 2 and out == ""                 # no wall pressure from a grain below the wall
    assert err.strip().endswith("bad.data: atom 1 has its centre at y = -0.02 m, below the wall: with radius 0.01 m "
                                "its centre must be at y >= 0.009 m (the wall is the plane y = 0; a Hertz contact "
                                "holds overlaps up to 0.1 R)")
    assert len(err.strip().splitlines()) == 1


def test_check_geometry_refuses_a_bad_width():
    with pytest.raises(ValueError, match="f: the lateral width must be > 0 m and finite, got nan"):
        check_geometry("f", np.zeros((2, 3)), np.ones(2), float("nan"))


def test_info_refuses_a_bad_file_in_one_line_and_labels_a_measured_pressure(good_file, tmp_path, capsys):
    with pytest.raises(SystemExit) as stop:
        cli(["info", edited(good_file, tmp_path, set_cells({7: {5: "nan"}}))])
    out, err = capsys.readouterr()
    assert stop.value.code == 2 and err.strip().endswith("bad.data: atom 7 has the non-finite coordinate y = nan")
    assert out == ""                                   # no number computed from a column that is refused
    chains = tmp_path / "chains.data"
    write_lammps_data(jw.column.chain_column(1000.0, n_layers=10), chains)
    cli(["info", str(chains)])
    first = capsys.readouterr().out.splitlines()[0]
    assert first.startswith("confining pressure  1000") and first.endswith("Pa (measured piston pressure)")
    cli(["info", str(chains), "--confining-pressure", "900"])
    assert capsys.readouterr().out.splitlines()[0] == "confining pressure  900 Pa (given)"
    cli(["info", "seed-1000Pa"])
    assert capsys.readouterr().out.splitlines()[0] == "confining pressure  1000 Pa (target)"


@pytest.mark.parametrize("name", ["seed-0.1Pa", "seed-100Pa", "seed-1000Pa", "seed-10000Pa", "seed-50000Pa"])
def test_each_shipped_pressure_is_four_independent_packings_at_rest_on_the_wall(name):
    members = jw.load_ensemble(name)
    assert len(members) >= 4
    np.testing.assert_array_equal(members[0].position, jw.load_column(name).position)   # member 0 is the column
    assert len({c.seed for c in members}) == len(members)                              # independent beds
    assert len({c.n_grains for c in members}) == 1                                    # one structure: they batch
    for c in members:
        # The wall carries P_c: Hertz's closed form on each grain's overlap with the plane y = 0.
        grains = c.group == 0
        overlap = np.clip(c.radius[grains] - c.position[grains, 1], 0.0, None)
        e_star = c.material.youngs_modulus / (2 * (1 - c.material.poisson_ratio ** 2))
        force = 4.0 / 3.0 * e_star * np.sqrt(c.radius[grains]) * overlap ** 1.5
        assert force.sum() / c.width ** 2 == pytest.approx(c.confining_pressure, rel=0.01)
    assert not np.allclose(members[1].position[:100], members[2].position[:100])
    with pytest.raises(ValueError, match=f"size must be an integer in 1..{len(members)}"):
        jw.load_ensemble(name, len(members) + 1)
