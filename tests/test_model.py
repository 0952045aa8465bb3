import json
import zipfile

import numpy as np
import pytest
from sklearn.cross_decomposition import PLSRegression

from cfr_addon.engine.cohort import demo_cohort
from cfr_addon.engine.model import (
    PCA,
    RIDGE_GRID,
    HFGGRModel,
    LinearMap,
    ModelError,
    TrainingData,
    choose_pls_components,
    choose_ridge,
    fit_pls,
    fit_ridge,
    normal_distances,
    skull_face_prior,
    train,
)


@pytest.fixture(scope="module")
def cohort():
    return demo_cohort(18, seed=1, resolution=3.0)


@pytest.fixture(scope="module")
def split(cohort):
    data = TrainingData.from_cohort(cohort)
    test = np.array([0, 7, 13])
    tr = np.setdiff1d(np.arange(len(cohort)), test)
    sub = data.subset(tr)
    return data, sub, test


@pytest.fixture(scope="module")
def model(split):
    return train(split[1], folds=3)


def test_pca_and_pls_building_blocks():
    rng = np.random.default_rng(0)
    latent = rng.normal(size=(40, 3))
    x = latent @ rng.normal(size=(3, 30)) + 0.01 * rng.normal(size=(40, 30)) + 5.0
    pca = PCA.fit(x, 0.999)
    assert pca.n_modes == 3
    assert np.allclose(pca.components @ pca.components.T, np.eye(3), atol=1e-10)
    assert np.abs(pca.reconstruct(pca.scores(x)) - x).max() < 0.1
    y = latent[:, :2] @ rng.normal(size=(2, 8)) + 0.05 * rng.normal(size=(40, 8))
    k, err = choose_pls_components(x, y, 8)
    assert k >= 2 and err[k - 1] <= err.min() + 1e-12
    sk = PLSRegression(n_components=2, scale=False).fit(x, y)
    assert np.allclose(LinearMap.from_pls(sk).predict(x), sk.predict(x))
    assert np.allclose(fit_pls(x, y, 2).predict(x), sk.predict(x))


@pytest.mark.parametrize("fit", ["skull", "face"])
def test_trained_model_beats_the_mean_face_on_held_out_subjects(split, model, fit):
    data, sub, test = split
    assert model.grid.targets.shape == (40,) and model.grid.step > 0
    assert model.meta["n_subjects"] == len(sub.ids)
    mean_face = sub.faces.mean(axis=0)
    errs, base = [], []
    for i in test:
        rec = model.reconstruct(data.skulls[i], prior=fit)
        assert rec.vertices.shape == data.faces[i].shape and np.isfinite(rec.vertices).all()
        assert rec.iterations >= 2 and rec.residual_mm < 5.0
        assert np.all(rec.sd_mm > 0) and rec.sd_mm.shape == (data.faces.shape[1],)
        errs.append(np.linalg.norm(rec.vertices - data.faces[i], axis=1).mean())
        base.append(np.linalg.norm(mean_face - data.faces[i], axis=1).mean())
    assert np.mean(errs) < np.mean(base)
    # the reconstruction is a plausible face: a face of the PCA model, placed on the skull
    # by a rigid motion
    from cfr_addon.engine.registration import procrustes

    fp = model.face_pca
    in_model = fp.reconstruct(rec.coefficients)[0].reshape(-1, 3)
    placed = procrustes(in_model, rec.vertices).apply(in_model)
    assert np.abs(placed - rec.vertices).max() < 1e-6


def test_ridge_and_the_skull_prior_recover_a_linear_relation():
    rng = np.random.default_rng(3)
    x = rng.normal(size=(60, 4))
    w = rng.normal(size=(3, 4))
    y = x @ w.T + np.array([1.0, -2.0, 0.5])
    lin = fit_ridge(x, y, rel_lambda=0.0)
    assert np.allclose(lin.coef, w) and np.allclose(lin.predict(x), y)
    noisy = y + 0.3 * rng.normal(size=y.shape)
    prior, cov, lam = skull_face_prior(x, noisy, folds=5)
    assert lam in RIDGE_GRID
    assert np.abs(prior.coef - w).max() < 0.1
    # the cross-validated error covariance is about the noise's, 0.09 I (plus the floor)
    assert np.allclose(cov, 0.09 * np.eye(3), atol=0.04)


def test_ridge_matches_scikit_learn_and_cross_validation_picks_the_strength():
    from sklearn.linear_model import Ridge

    rng = np.random.default_rng(5)
    x = rng.normal(size=(50, 6)) * np.array([5.0, 3.0, 2.0, 1.0, 0.5, 0.2])
    y = x[:, :2] @ rng.normal(size=(2, 4)) + rng.normal(size=(50, 4))
    lin = fit_ridge(x, y, rel_lambda=0.3)
    # the strength is relative: 0.3 x the mean column variance (sum of squares / columns)
    xc = x - x.mean(axis=0)
    alpha = 0.3 * float((xc**2).sum()) / x.shape[1]
    sk = Ridge(alpha=alpha).fit(x, y)
    assert np.allclose(lin.coef, sk.coef_) and np.allclose(lin.predict(x), sk.predict(x))
    # an exact relation wants the weakest ridge, a response of pure noise the strongest
    exact, err = choose_ridge(x, x @ rng.normal(size=(6, 3)))
    assert exact == RIDGE_GRID[0] and err[0] == err.min()
    noise, _ = choose_ridge(x, rng.normal(size=(50, 3)))
    assert noise == RIDGE_GRID[-1]


def test_a_skull_far_outside_the_training_skulls_gets_a_warning(split, model):
    data, _, test = split
    held = model.meta["skull_t2_held_out"]
    assert 0.0 < held["median"] < held["p99"]
    typical = model.reconstruct(data.skulls[test[0]])
    assert typical.skull_t2 < held["p99"] and typical.warnings == ()
    mean = model.skull_pca.mean.reshape(-1, 3)
    odd = model.reconstruct(mean + 4.0 * (data.skulls[test[0]] - mean))
    # T^2 is quadratic in the scores (up to the rigid alignment's share of the change)
    assert odd.skull_t2 == pytest.approx(16.0 * typical.skull_t2, rel=0.2)
    assert len(odd.warnings) == 1 and "unlike the model's training skulls" in odd.warnings[0]
    # a model without the limit (trained before the check) gives no warning
    from dataclasses import replace

    old = replace(model, meta={k: v for k, v in model.meta.items()
                               if k != "skull_t2_held_out"})
    assert old.reconstruct(mean + 4.0 * (data.skulls[test[0]] - mean)).warnings == ()


def test_normal_distances_are_signed_offsets_along_the_normal():
    from cfr_addon.engine.shapes import icosphere

    ball = icosphere(4, radius=50.0)
    rng = np.random.default_rng(0)
    d = rng.uniform(-2.0, 2.0, 40)
    dirs = rng.normal(size=(40, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    got = normal_distances(dirs * (50.0 + d)[:, None], ball.vertices, ball.faces)
    # the facets lie up to 50 (1 - cos(half an edge's angle)) ~ 0.1 mm inside the sphere
    assert np.allclose(got, d, atol=0.12) and np.corrcoef(got, d)[0, 1] > 0.999


def test_skull_fit_goes_from_its_prior_to_the_grid_as_their_weights_change(split, model):
    """The "skull" fit is a MAP estimate: with an uninformative grid it is the skull's own
    prediction, with an uninformative prior it follows the predicted grid more closely."""
    from dataclasses import replace

    data, _, test = split
    skull = data.skulls[test[0]]
    prior_only = replace(model, normal_cov=model.normal_cov * 1e9).reconstruct(skull)
    assert np.abs(prior_only.vertices - model.skull_predicted_face(skull)).max() < 1e-3
    # moving the prior's mean by 2 SD of each face mode moves the face; with a flat prior
    # the grid alone decides and the prior's mean no longer matters
    shift = 2.0 * np.sqrt(model.face_pca.variances)
    moved = replace(model.prior, intercept=model.prior.intercept + shift)
    both = model.reconstruct(skull).vertices
    both_moved = replace(model, prior=moved).reconstruct(skull).vertices
    assert np.linalg.norm(both - both_moved, axis=1).mean() > 1.0
    flat = replace(model, prior_cov=model.prior_cov * 1e8)
    grid_only = flat.reconstruct(skull).vertices
    grid_only_moved = replace(flat, prior=moved).reconstruct(skull).vertices
    assert np.linalg.norm(grid_only - grid_only_moved, axis=1).mean() < 0.05
    with pytest.raises(ValueError, match="prior must be"):
        model.reconstruct(skull, prior="grid")


@pytest.mark.parametrize("fit", ["skull", "face"])
def test_a_tiny_change_of_the_skull_makes_a_tiny_change_of_the_face(split, model, fit):
    """The fit settles on one face: it does not cycle between closest points (with facet
    normals the skull fit did, and 1e-4 mm of input noise moved faces by millimetres)."""
    data, _, test = split
    for i in test:
        skull = data.skulls[i]
        noise = 1e-4 * np.random.default_rng(int(i)).normal(size=skull.shape)
        a = model.reconstruct(skull, prior=fit)
        b = model.reconstruct(skull + noise, prior=fit)
        assert a.iterations < 30 and np.abs(a.vertices - b.vertices).max() < 0.02


def test_save_load_round_trip_is_bit_identical(split, model, tmp_path):
    data, _, test = split
    path = model.save(tmp_path / "m.npz")
    back = HFGGRModel.load(path, expect_template=(data.skull_faces, data.face_faces))
    for fit in ("skull", "face"):
        a = model.reconstruct(data.skulls[test[0]], prior=fit)
        b = back.reconstruct(data.skulls[test[0]], prior=fit)
        assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.sd_mm, b.sd_mm)
    with np.load(path, allow_pickle=False) as z:
        meta = json.loads(str(z["meta"]))
    assert meta["units"] == "mm" and meta["training_ids"] == list(model.meta["training_ids"])


def _rewrite(src, dst, change):
    with np.load(src, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    change(arrays)
    with open(dst, "wb") as fh:
        np.savez(fh, **arrays)


def test_bad_model_files_are_refused_clearly(split, model, tmp_path):
    data = split[0]
    good = model.save(tmp_path / "good.npz")
    raw = good.read_bytes()
    (tmp_path / "cut.npz").write_bytes(raw[: len(raw) // 2])
    with pytest.raises(ModelError, match="truncated"):
        HFGGRModel.load(tmp_path / "cut.npz")

    def tamper(a):
        a["pls_coef"] = a["pls_coef"] * 1.01
    _rewrite(good, tmp_path / "tampered.npz", tamper)
    with pytest.raises(ModelError, match="modified or damaged"):
        HFGGRModel.load(tmp_path / "tampered.npz")

    def old_version(a):
        m = json.loads(str(a["meta"]))
        m["format_version"] = 99
        a["meta"] = np.array(json.dumps(m))
    _rewrite(good, tmp_path / "v99.npz", old_version)
    with pytest.raises(ModelError, match="version 99"):
        HFGGRModel.load(tmp_path / "v99.npz")
    with pytest.raises(ModelError, match="another template"):
        HFGGRModel.load(good, expect_template=(data.skull_faces, data.face_faces[::-1]))
    with zipfile.ZipFile(tmp_path / "pickled.npz", "w") as zf:  # an object array: pickled
        with zf.open("meta.npy", "w") as fh:
            np.lib.format.write_array(fh, np.array([{"a": 1}], dtype=object),
                                      allow_pickle=True)
    with pytest.raises(ModelError, match="non-array"):
        HFGGRModel.load(tmp_path / "pickled.npz")
    with pytest.raises(ModelError, match="does not exist"):
        HFGGRModel.load(tmp_path / "missing.npz")
    (tmp_path / "notes.npz").write_text("not a model\n")  # a text file named like a model
    with pytest.raises(ModelError, match=r"not an \.npz archive"):
        HFGGRModel.load(tmp_path / "notes.npz")


def test_partial_skull_widens_the_uncertainty_where_bone_is_missing(cohort, split, model):
    data, _, test = split
    i = test[1]
    parts = np.asarray(cohort.skull_parts)
    from cfr_addon.engine.cohort import SKULL_PARTS

    mandible = parts == SKULL_PARTS.index("mandible")
    assert mandible.any()
    full = model.reconstruct(data.skulls[i])
    part = model.reconstruct(data.skulls[i], observed=~mandible)
    assert part.observed_share < 1.0
    assert np.all(part.sd_mm >= full.sd_mm - 1e-9) and np.any(part.sd_mm > full.sd_mm)
    # the skull scores estimated without the mandible move by about their posterior SD
    s_full, _ = model.skull_scores(data.skulls[i])
    s_part, cov = model.skull_scores(data.skulls[i], ~mandible)
    z = np.abs(s_part - s_full) / np.sqrt(np.diag(cov))
    assert np.all(z < 4.0) and np.median(z) < 2.0
    err_full = np.linalg.norm(full.vertices - data.faces[i], axis=1).mean()
    err_part = np.linalg.norm(part.vertices - data.faces[i], axis=1).mean()
    assert err_part < 3 * err_full + 2.0  # still a face, not a collapse
    with pytest.raises(ModelError, match="register it first"):
        model.reconstruct(data.skulls[i][:-1])


def test_raw_skull_in_another_pose_and_without_mandible(cohort, split, model):
    """The pipeline for a user's skull: any pose and topology, part missing."""
    from cfr_addon.engine.cohort_variants import skull_without_mandible
    from cfr_addon.engine.mesh import TriMesh
    from cfr_addon.engine.reconstruct import reconstruct_skull

    data, _, test = split
    i = test[2]
    a = np.radians(7)
    rot = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    shift = np.array([25.0, -10.0, 40.0])
    cut = skull_without_mandible(cohort, i)
    raw = TriMesh(cut.mesh.vertices @ rot.T + shift, cut.mesh.faces)
    out = reconstruct_skull(model, raw)
    assert out.quality.ok and 0.05 < 1 - out.matched.mean() < 0.5
    truth = data.faces[i] @ rot.T + shift
    err = np.linalg.norm(out.face.vertices - truth, axis=1).mean()
    direct = model.reconstruct(data.skulls[i])
    err_direct = np.linalg.norm(direct.vertices - data.faces[i], axis=1).mean()
    assert err < err_direct + 1.5, (err, err_direct)
    assert out.sd_mm.shape == (data.faces.shape[1],)


def test_training_grids_in_worker_processes_are_identical(split):
    from cfr_addon.engine.model import GridSpec, training_grids

    data = split[1]
    sub = data.subset(slice(0, 4))
    spec = GridSpec(12, 5, sub.nose_tip, np.array([0.0, -1.0, 0.0]), np.array([0.0, 0.0, 1.0]))
    g1, s1 = training_grids(sub, spec)
    g2, s2 = training_grids(sub, spec, jobs=2)
    assert np.array_equal(g1, g2) and s1.step == s2.step
    assert np.array_equal(s1.targets, s2.targets)


def test_training_reports_progress_and_stops_when_the_callback_raises(split):
    data = split[1]
    sub = data.subset(slice(0, 6))
    seen = []
    train(sub, n_paths=12, n_steps=5, folds=2, progress=lambda f, what: seen.append((f, what)))
    fractions = [f for f, _ in seen]
    assert fractions == sorted(fractions) and fractions[-1] == 1.0 and 0 < fractions[0] < 1
    assert any("face 6 of 6" in what for _, what in seen)

    class Stop(Exception):
        pass

    def cancel(f, what):
        if f > 0.3:
            raise Stop
    with pytest.raises(Stop):
        train(sub, n_paths=12, n_steps=5, folds=2, progress=cancel)


def test_pca_with_all_variance_keeps_every_mode():
    x = np.random.default_rng(3).normal(size=(10, 50))
    pca = PCA.fit(x, 1.0)
    assert pca.n_modes == 9  # rank of 10 centred rows
    assert np.allclose(pca.reconstruct(pca.scores(x)), x)
