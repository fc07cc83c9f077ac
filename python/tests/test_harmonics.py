"""Groups, irreps, isotypic decompositions and equivariant maps: the numbers of ``dha analyze``,
and the properties that define them."""
import json

import numpy as np
import pytest

import dha


@pytest.mark.parametrize("name", ["C5", "C10", "D4", "K4", "K4xC2", "C2xD3"])
def test_a_group_is_what_dha_analyze_prints(cli, name):
    report = json.loads(cli("analyze", "group", name).stdout)
    g = dha.Group(name)
    assert g.order == report["order"]
    assert g.elements == report["elements"]
    assert g.generator_names == [x["name"] for x in report["generators"]]
    assert g.generators == [x["element"] for x in report["generators"]]
    assert [(k.id, k.dim, k.type) for k in g.irreps] == [(k["id"], k["dim"], k["type"]) for k in report["irreps"]]
    regular = g.regular().decompose()
    assert list(regular.multiplicities.values()) == report["regular"]["multiplicities"]
    assert regular.max_error == report["regular"]["max_error"]


def test_the_group_table_and_characters_are_those_of_a_group():
    g = dha.Group("D4")
    table = np.array(g.cayley_table())
    n = g.order
    assert sorted(table[0]) == list(range(n)) and list(table[0]) == list(range(n))
    for a in range(n):
        assert sorted(table[a]) == list(range(n))
        assert g.compose(a, g.inverse(a)) == 0
    chars = g.character_table()
    # Orthogonality of characters, weighted by the endomorphism dimension (all real type: 1).
    x = chars.to_numpy()
    np.testing.assert_allclose(x @ x.T / n, np.eye(len(x)), atol=1e-12)
    assert list(chars.index) == [k.id for k in g.irreps] and list(chars.columns) == g.elements


def test_the_mini_cheetah_state_decomposes_as_dha_analyze_rep_says(cli):
    report = json.loads(cli("analyze", "rep", "--robot", "mini_cheetah", "--group", "K4xC2").stdout)
    rep = dha.Representation.robot("mini_cheetah", "K4xC2")
    d = rep.decompose()
    assert rep.dim == report["dim"] == 46
    assert [(s["irrep"], s["multiplicity"], s["dim"]) for s in d.subspaces] == [
        (s["irrep"], s["multiplicity"], s["dim"]) for s in report["isotypic"]
    ]
    assert d.max_error == report["max_error"]
    q = d.Q
    np.testing.assert_allclose(q.T @ q, np.eye(46), atol=1e-12)
    for g in range(rep.group.order):
        block = q.T @ rep.matrices[g] @ q
        np.testing.assert_allclose(block, d.block_form(g), atol=1e-12)
        # Block diagonal: nothing outside the isotypic subspaces' squares.
        mask = np.zeros_like(block, dtype=bool)
        for s in d.subspaces:
            mask[s["start"]:s["end"], s["start"]:s["end"]] = True
        assert np.abs(block[~mask]).max() < 1e-12
    # The subspaces tile the coordinates in order.
    assert [s["start"] for s in d.subspaces] == [0] + [s["end"] for s in d.subspaces[:-1]]


def test_a_representation_from_generator_matrices_is_the_one_they_generate():
    c = np.cos(2 * np.pi / 5)
    s = np.sin(2 * np.pi / 5)
    r = np.array([[[c, -s], [s, c]]])
    rep = dha.Representation.from_generators("C5", r)
    assert rep.dim == 2 and rep.group.order == 5
    np.testing.assert_allclose(rep.matrices[2], r[0] @ r[0], atol=1e-14)
    generated = dha.Representation.generated_by(r)
    assert generated.group.order == 5
    assert sum(generated.multiplicities.values()) == 1


@pytest.mark.parametrize("name", ["C5", "D4", "K4xC2"])
def test_equivariant_maps_commute_with_the_group_and_the_projection_is_the_group_average(name):
    g = dha.Group(name)
    rep_in = dha.Representation.direct_sum([g.regular(), g.regular()])
    rep_out = g.regular()
    maps = dha.EquivariantMaps(rep_in, rep_out)
    basis = dha.equivariant_basis(rep_in, rep_out)
    assert basis.shape == (maps.dim, rep_out.dim, rep_in.dim)
    # Two copies of the regular representation into one: sum_k 2 d_k^2 / S_k ... = 2 |G|.
    assert maps.dim == 2 * g.order
    for w in basis:
        for a in range(g.order):
            np.testing.assert_allclose(w @ rep_in.matrices[a], rep_out.matrices[a] @ w, atol=1e-12)
    w = np.random.default_rng(0).normal(size=(rep_out.dim, rep_in.dim))
    projected = dha.project_equivariant(w, rep_in, rep_out)
    average = sum(rep_out.matrices[a] @ w @ rep_in.matrices[a].T for a in range(g.order)) / g.order
    np.testing.assert_allclose(projected, average, atol=1e-12)
    np.testing.assert_allclose(maps.project(projected), projected, atol=1e-12)
    theta = np.arange(maps.dim, dtype=float)
    np.testing.assert_allclose(maps.matrix(theta), np.tensordot(theta, basis, axes=1), atol=1e-12)
