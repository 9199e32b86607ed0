"""File formats: round trips, interoperability with pynrrd/nibabel, and
broken files."""

import gzip
import os

import nibabel as nib
import nrrd
import numpy as np
import pytest

import fieldray as fr

DTYPES = [np.uint8, np.uint16, np.float32]


def sample(dtype, shape=(5, 6, 7)):
    rng = np.random.default_rng(1)
    if np.dtype(dtype).kind == "f":
        return rng.standard_normal(shape).astype(dtype)
    return rng.integers(0, np.iinfo(dtype).max, shape, endpoint=True).astype(dtype)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("ext", [".nrrd", ".nhdr", ".nii", ".nii.gz", ".npz"])
def test_round_trip_keeps_values_dtype_spacing_origin(tmp_path, dtype, ext):
    vol = fr.Volume(sample(dtype), spacing=(0.5, 1.25, 2.0), origin=(-3.0, 4.5, 10.0))
    path = tmp_path / f"v{ext}"
    fr.save(vol, path)
    back = fr.load(path)
    assert back.dtype == np.dtype(dtype)
    assert back.shape == vol.shape
    np.testing.assert_array_equal(back.array, vol.array)
    np.testing.assert_allclose(back.spacing, vol.spacing, rtol=1e-6)
    np.testing.assert_allclose(back.origin, vol.origin, rtol=1e-6)
    # Nothing but the file itself (and a detached data file) is left behind.
    leftovers = sorted(p.name for p in tmp_path.iterdir())
    assert all(not n.startswith(".fieldray-") for n in leftovers), leftovers


@pytest.mark.parametrize("encoding", ["raw", "gzip"])
def test_nrrd_encodings_and_detached_data(tmp_path, encoding):
    vol = fr.Volume(sample(np.uint16), spacing=(1, 2, 3))
    fr.save(vol, tmp_path / "a.nhdr", encoding=encoding)
    files = sorted(p.name for p in tmp_path.iterdir())
    assert "a.nhdr" in files and len(files) == 2, files  # header + detached data
    np.testing.assert_array_equal(fr.load(tmp_path / "a.nhdr").array, vol.array)
    fr.save(vol, tmp_path / "b.nrrd", encoding=encoding)
    _, header = nrrd.read(str(tmp_path / "b.nrrd"))
    assert header["encoding"] == encoding


def test_nrrd_written_here_is_read_by_pynrrd(tmp_path):
    a = sample(np.float32)
    fr.save(fr.Volume(a, spacing=(0.5, 0.25, 2.0), origin=(1, 2, 3)), tmp_path / "x.nrrd")
    data, header = nrrd.read(str(tmp_path / "x.nrrd"))  # pynrrd's default: Fortran order
    np.testing.assert_array_equal(data, a.T)
    assert list(header["sizes"]) == [7, 6, 5]
    np.testing.assert_allclose(np.diag(header["space directions"]), [0.5, 0.25, 2.0])
    np.testing.assert_allclose(header["space origin"], [1, 2, 3])


def test_nrrd_written_by_pynrrd_is_read_here(tmp_path):
    a = sample(np.uint8)  # [z, y, x]
    header = {"spacings": [0.7, 0.8, 0.9]}
    nrrd.write(str(tmp_path / "p.nrrd"), a.T.copy(), header)  # x fastest in the file
    v = fr.load(tmp_path / "p.nrrd")
    np.testing.assert_array_equal(v.array, a)
    np.testing.assert_allclose(v.spacing, (0.7, 0.8, 0.9))
    header = {"space directions": np.diag([2.0, 3.0, 4.0]), "space origin": [5.0, 6.0, 7.0],
              "space": "left-posterior-superior"}
    nrrd.write(str(tmp_path / "q.nhdr"), a.T.copy(), header, detached_header=True)
    v = fr.load(tmp_path / "q.nhdr")
    np.testing.assert_array_equal(v.array, a)
    assert v.spacing == (2.0, 3.0, 4.0) and v.origin == (5.0, 6.0, 7.0)


def test_nifti_interoperates_with_nibabel(tmp_path):
    a = sample(np.int16)  # a common CT type: converted to float32 on load
    affine = np.diag([0.9, 0.8, 2.5, 1.0])
    affine[:3, 3] = [-100, -120, 30]
    nib.save(nib.Nifti1Image(a.T.copy(), affine), str(tmp_path / "ct.nii.gz"))
    v = fr.load(tmp_path / "ct.nii.gz")
    assert v.dtype == np.float32
    np.testing.assert_array_equal(v.array, a.astype(np.float32))
    np.testing.assert_allclose(v.spacing, (0.9, 0.8, 2.5), rtol=1e-6)
    np.testing.assert_allclose(v.origin, (-100, -120, 30))
    fr.save(fr.Volume(sample(np.uint8), spacing=(1, 2, 3)), tmp_path / "o.nii")
    img = nib.load(str(tmp_path / "o.nii"))
    assert img.header.get_zooms()[:3] == (1.0, 2.0, 3.0)
    np.testing.assert_array_equal(np.asarray(img.dataobj).T, fr.load(tmp_path / "o.nii").array)


def test_npy_and_hints(tmp_path):
    a = sample(np.float32)
    np.save(tmp_path / "a.npy", a)
    v = fr.load(tmp_path / "a.npy", spacing=(2, 2, 2))
    np.testing.assert_array_equal(v.array, a)
    assert v.spacing == (2.0, 2.0, 2.0)
    with pytest.warns(UserWarning, match="no spacing"):
        fr.save(v, tmp_path / "b.npy")
    np.testing.assert_array_equal(np.load(tmp_path / "b.npy"), a)


@pytest.mark.parametrize("byteorder", ["little", "big"])
def test_raw_with_hints_and_byte_order(tmp_path, byteorder):
    a = sample(np.uint16)
    a.astype(">u2" if byteorder == "big" else "<u2").tofile(tmp_path / "d.raw")
    v = fr.load(tmp_path / "d.raw", shape=a.shape, dtype="uint16", byteorder=byteorder,
                spacing=(1, 1, 4))
    np.testing.assert_array_equal(v.array, a)
    assert v.spacing == (1.0, 1.0, 4.0)


def test_raw_shape_and_dtype_from_file_name(tmp_path):
    a = sample(np.uint8)  # (5, 6, 7) = z, y, x
    a.tofile(tmp_path / "bonsai_7x6x5_uint8.raw")
    v = fr.load(tmp_path / "bonsai_7x6x5_uint8.raw")
    np.testing.assert_array_equal(v.array, a)
    fr.save(v, tmp_path / "copy_7x6x5_uint8.raw")
    np.testing.assert_array_equal(fr.load(tmp_path / "copy_7x6x5_uint8.raw").array, a)


def test_raw_of_the_wrong_size_is_refused(tmp_path):
    np.zeros(100, np.uint8).tofile(tmp_path / "x.raw")
    with pytest.raises(ValueError, match="size is 100 bytes.*needs 210 bytes"):
        fr.load(tmp_path / "x.raw", shape=(5, 6, 7), dtype="uint8")
    with pytest.raises(ValueError, match="shape="):
        fr.load(tmp_path / "x.raw")


def test_truncated_and_corrupt_files_raise_clear_errors(tmp_path):
    vol = fr.Volume(sample(np.float32, (20, 20, 20)))
    for ext in (".nrrd", ".nii.gz", ".npy", ".npz", ".nii"):
        p = tmp_path / f"t{ext}"
        fr.save(vol, p)
        data = p.read_bytes()
        p.write_bytes(data[: len(data) // 2])
        with pytest.raises(OSError, match=os.path.basename(p)):
            fr.load(p)
    garbage = tmp_path / "g.nrrd"
    garbage.write_bytes(b"not a nrrd at all\n" * 10)
    with pytest.raises(fr.FormatError, match="NRRD"):
        fr.load(garbage)
    gz = tmp_path / "g.nii.gz"
    gz.write_bytes(gzip.compress(b"\0" * 400))
    with pytest.raises(fr.FormatError, match="NIfTI"):
        fr.load(gz)


def test_missing_files_and_unknown_extensions(tmp_path):
    with pytest.raises(FileNotFoundError, match="^path: no such file .*nope.nrrd"):
        fr.load(tmp_path / "nope.nrrd")
    with pytest.raises(ValueError, match="^path: unknown volume extension"):
        fr.load(tmp_path / "a.vtk")
    with pytest.raises(TypeError, match="unknown hint"):
        fr.load(tmp_path / "a.nrrd", shape=(1, 2, 3))
    with pytest.raises(FileNotFoundError, match="^path: directory .* does not exist"):
        fr.save(fr.Volume(sample(np.uint8)), tmp_path / "no" / "dir.nrrd")


def test_files_with_nan_are_refused(tmp_path):
    a = sample(np.float32)
    a[1, 2, 3] = np.nan
    np.save(tmp_path / "n.npy", a)
    with pytest.raises(ValueError, match=r"NaN.*\(1, 2, 3\)"):
        fr.load(tmp_path / "n.npy")


# -- orientation: permuted/flipped affines are loaded oriented ---------------

def _stored(shape=(4, 5, 6)):
    """Distinct values, in a file's own [i, j, k] order (x fastest)."""
    return np.arange(np.prod(shape), dtype=np.float32).reshape(shape)


def _affine(lin, origin):
    a = np.eye(4)
    a[:3, :3] = lin
    a[:3, 3] = origin
    return a


def _assert_world(v, stored, affine):
    """Every stored voxel (i, j, k) lands, in the loaded Volume, at the world
    position affine @ (i, j, k) (index -> world: origin + index * spacing)."""
    ijk = np.indices(stored.shape).reshape(3, -1)
    world = (affine @ np.vstack([ijk, np.ones(ijk.shape[1])]))[:3]
    idx = (world - np.asarray(v.origin)[:, None]) / np.asarray(v.spacing)[:, None]
    np.testing.assert_allclose(idx, np.round(idx), atol=1e-6)
    x, y, z = np.round(idx).astype(int)
    np.testing.assert_array_equal(v.array[z, y, x], stored[tuple(ijk)])


LAS = _affine(np.diag([-2.0, 3.0, 4.0]), [30.0, -20.0, 5.0])
RAS = _affine(np.diag([2.0, 3.0, 4.0]), [-30.0, -20.0, 5.0])
# Coronal-like: file axis i -> +x, j -> +z (superior), k -> -y (posterior).
CORONAL = _affine([[2.0, 0, 0], [0, 0, -4.0], [0, 3.0, 0]], [-3.0, 25.0, -7.0])


@pytest.mark.parametrize("name, affine, expected", [
    ("las", LAS, lambda s: s[::-1, :, :]),
    ("ras", RAS, lambda s: s),
    ("coronal", CORONAL, lambda s: s.transpose(0, 2, 1)[:, ::-1, :]),
])
def test_nifti_affine_flips_and_permutations_are_loaded_oriented(tmp_path, name, affine,
                                                                 expected):
    import warnings
    stored = _stored()
    path = tmp_path / f"{name}.nii.gz"
    nib.save(nib.Nifti1Image(stored, affine), str(path))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no warning for a permutation or flip
        v = fr.load(path)
    np.testing.assert_array_equal(v.array, expected(stored).T)  # [z, y, x] of RAS axes
    assert all(s > 0 for s in v.spacing)
    _assert_world(v, stored, affine)
    np.testing.assert_array_equal(v.source_affine, affine)
    assert v.source_space == "RAS"
    assert v.source_axes == nib.aff2axcodes(affine)
    assert v.reoriented == (name != "ras") and not v.oblique
    assert "stored " + "".join(nib.aff2axcodes(affine)) in v.orientation_summary()
    # Saved back: the file has the original layout and voxel-to-world mapping.
    for out in ("back.nii", "back.nii.gz"):
        fr.save(v, tmp_path / out)
        img = nib.load(str(tmp_path / out))
        np.testing.assert_allclose(img.affine, affine, atol=1e-5)
        np.testing.assert_array_equal(np.asarray(img.dataobj), stored)
    again = fr.load(tmp_path / "back.nii")
    np.testing.assert_array_equal(again.array, v.array)
    assert again.origin == pytest.approx(v.origin) and again.spacing == pytest.approx(v.spacing)


def test_las_nifti_lands_left_and_right_where_the_affine_puts_them(tmp_path):
    """RAS+: +x runs from the patient's left to the right. An LAS file
    stores its first voxel on the right (largest x)."""
    stored = np.zeros((4, 5, 6), np.float32)
    stored[0, 2, 3] = 1.0  # the first sample along i: world x = 30 (right)
    nib.save(nib.Nifti1Image(stored, LAS), str(tmp_path / "las.nii"))
    v = fr.load(tmp_path / "las.nii")
    z, y, x = np.argwhere(v.array == 1.0)[0]
    assert v.origin[0] + x * v.spacing[0] == pytest.approx(30.0)
    assert v.bounds == (pytest.approx((24.0, -20.0, 5.0)), pytest.approx((30.0, -8.0, 25.0)))


def test_oblique_nifti_warns_once_and_keeps_the_grid(tmp_path):
    import warnings
    c, s = np.cos(np.radians(30)), np.sin(np.radians(30))
    affine = _affine(np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]]) @ np.diag([2.0, 3.0, 4.0]),
                     [1.0, 2.0, 3.0])
    stored = _stored()
    path = tmp_path / "oblique.nii"
    nib.save(nib.Nifti1Image(stored, affine), str(path))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        v = fr.load(path)
    assert [w.category for w in caught] == [fr.io.ObliqueAffineWarning]
    message = str(caught[0].message)
    assert str(path) in message and "oblique" in message
    assert caught[0].lineno == 0  # no source line printed under it
    np.testing.assert_array_equal(v.array, stored.T)  # not resampled, as before
    np.testing.assert_allclose(v.spacing, (2.0, 3.0, 4.0))
    np.testing.assert_allclose(v.origin, (1.0, 2.0, 3.0))
    assert v.oblique and "oblique" in v.orientation_summary()
    fr.save(v, tmp_path / "back.nii")
    img = nib.load(str(tmp_path / "back.nii"))
    np.testing.assert_allclose(img.affine, affine, atol=1e-5)
    np.testing.assert_array_equal(np.asarray(img.dataobj), stored)


def test_nrrd_negative_space_directions_are_loaded_oriented(tmp_path):
    import warnings
    stored = _stored()
    dirs = np.array([[-0.5, 0, 0], [0, -0.75, 0], [0, 0, 2.0]])  # rows: file axes
    origin = np.array([10.0, 20.0, -5.0])
    header = {"space": "left-posterior-superior", "space directions": dirs,
              "space origin": origin}
    nrrd.write(str(tmp_path / "lps.nrrd"), stored, header)  # stored is [i, j, k]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        v = fr.load(tmp_path / "lps.nrrd")
    np.testing.assert_array_equal(v.array, stored[::-1, ::-1, :].T)
    np.testing.assert_allclose(v.spacing, (0.5, 0.75, 2.0))
    np.testing.assert_allclose(v.origin, (10.0 - 3 * 0.5, 20.0 - 4 * 0.75, -5.0))
    affine = _affine(dirs.T, origin)
    _assert_world(v, stored, affine)
    assert v.source_space == "LPS"
    fr.save(v, tmp_path / "back.nhdr")
    data, back = nrrd.read(str(tmp_path / "back.nhdr"))
    np.testing.assert_array_equal(data, stored)
    np.testing.assert_allclose(back["space directions"], dirs)
    np.testing.assert_allclose(back["space origin"], origin)
    assert back["space"] == "left-posterior-superior"
    # To NIfTI (a RAS+ world): the LPS mapping converted, not relabelled.
    fr.save(v, tmp_path / "lps.nii")
    img = nib.load(str(tmp_path / "lps.nii"))
    np.testing.assert_allclose(img.affine, np.diag([-1.0, -1, 1, 1]) @ affine, atol=1e-5)
    np.testing.assert_array_equal(np.asarray(img.dataobj), stored)


def test_mri_like_head_stored_las_renders_like_the_ras_file(tmp_path):
    """The issue's end-to-end case: an MRI-like head written with a flipped
    (LAS) affine, as many templates are, renders through the command line
    exactly as the same head stored RAS, facing where its anatomy says."""
    from PIL import Image

    from fieldray.cli import main

    head = fr.datasets.head(48)
    ras = head.array.T  # the file's own [i, j, k] order, RAS
    h = head.spacing[0]
    origin = np.asarray(head.origin)
    nib.save(nib.Nifti1Image(ras, _affine(np.diag([h, h, h]), origin)),
             str(tmp_path / "ras.nii.gz"))
    right = origin[0] + (ras.shape[0] - 1) * h
    nib.save(nib.Nifti1Image(np.ascontiguousarray(ras[::-1]),
                             _affine(np.diag([-h, h, h]), [right, origin[1], origin[2]])),
             str(tmp_path / "las.nii.gz"))
    px = {}
    for name in ("ras", "las"):
        for view in ("anterior", "left"):
            out = tmp_path / f"{name}_{view}.png"
            assert main(["render", str(tmp_path / f"{name}.nii.gz"), "-o", str(out), "--tf",
                         "isosurface", "--shading", "--view", view, "--size", "64",
                         "--background", "black", "-q"]) == 0
            px[name, view] = np.asarray(Image.open(out).convert("L")).astype(float)
    for view in ("anterior", "left"):
        np.testing.assert_array_equal(px["las", view], px["ras", view])
    # A head in view, well exposed: neither a speck nor blown out.
    face = px["ras", "anterior"]
    covered = face > 20
    assert 0.08 < covered.mean() < 0.9
    assert (face[covered] >= 255).mean() < 0.05
