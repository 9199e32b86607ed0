"""Bricked Zarr volumes (thesis ch. 6.4.1, fieldray.bricks): bricks against
NumPy slices with apron and edge replication, value masks against a
per-cell brute force, culling against sampled trilinear values, damaged
stores, bounded memory for raw files and slab generators, lazy loading,
the CLI, and atomic writes."""

import os
import tracemalloc

import numpy as np
import pytest
import zarr

import fieldray as fr
from fieldray import bricks, datasets
from fieldray.bricks import BrickStore, write_bricked
from fieldray.cli import main

SHAPE = (37, 29, 41)  # nz, ny, nx: non-cubic, no side a multiple of a brick
SPACING, ORIGIN = (0.5, 1.25, 2.0), (-3.0, 4.5, 10.0)


def sample_array(dtype, shape=SHAPE, seed=3):
    """Smooth blobs plus noise and a flat zero corner (so some bricks are
    constant and get culled)."""
    rng = np.random.default_rng(seed)
    z, y, x = np.indices(shape, dtype=np.float64)
    v = np.zeros(shape)
    for _ in range(3):
        c = rng.uniform(0.3, 0.7, 3) * shape
        v += np.exp(-((z - c[0]) ** 2 + (y - c[1]) ** 2 + (x - c[2]) ** 2) / 40.0)
    v = v / v.max() + 0.05 * rng.standard_normal(shape)
    v[:12, :10, :12] = 0.0
    v = np.clip(v, 0, 1)
    if np.dtype(dtype) == np.uint8:
        return np.round(v * 255).astype(np.uint8)
    return v.astype(np.float32)


def expected_brick(a, index, B, A):
    """Voxels b·B − A … b·B + B + A per axis, indices clipped to the volume
    (edge replication), by fancy indexing."""
    idx = [np.clip(np.arange(b * B - A, b * B + B + A + 1), 0, n - 1)
           for b, n in zip(index, a.shape, strict=True)]
    return a[np.ix_(*idx)]


def corner_minmax(v):
    """Per cell min and max of its 8 corners, from the 8 shifted views."""
    views = [v[dz:v.shape[0] - 1 + dz, dy:v.shape[1] - 1 + dy, dx:v.shape[2] - 1 + dx]
             for dz in (0, 1) for dy in (0, 1) for dx in (0, 1)]
    return np.min(views, axis=0), np.max(views, axis=0)


def reference_masks(a, B, bins):
    """Bit i of a brick iff the value interval [min, max] of one of its cells
    meets bin i = [e_i, e_i+1) (the last bin closed), over all cells."""
    lo, hi = float(a.min()), float(a.max())
    e = np.linspace(lo, hi if hi > lo else lo + 1, bins + 1)
    cmin, cmax = corner_minmax(a.astype(np.float64))
    nb = [-(-(n - 1) // B) for n in a.shape]
    out = np.zeros((*nb, bins), bool)
    for bz in range(nb[0]):
        for by in range(nb[1]):
            for bx in range(nb[2]):
                sl = tuple(slice(b * B, b * B + B) for b in (bz, by, bx))
                m0, m1 = cmin[sl].ravel()[:, None], cmax[sl].ravel()[:, None]
                upper = np.r_[e[1:-1], np.inf][None]  # the last bin includes hi
                out[bz, by, bx] = ((m0 < upper) & (m1 >= e[:-1][None])).any(0)
    return out


def unpack(masks, bins):
    return np.unpackbits(masks, axis=-1, bitorder="little")[..., :bins].astype(bool)


@pytest.fixture(scope="module")
def stores(tmp_path_factory):
    """``{(dtype, brick, apron): (array, store)}``."""
    tmp = tmp_path_factory.mktemp("bricks")
    out = {}
    for dtype in (np.uint8, np.float32):
        a = sample_array(dtype)
        for B, A in ((8, 1), (16, 1), (8, 2)):
            path = tmp / f"{np.dtype(dtype).name}_{B}_{A}.zarr"
            vol = fr.Volume(a, spacing=SPACING, origin=ORIGIN)
            out[(np.dtype(dtype).name, B, A)] = (a, write_bricked(vol, path, brick=B, apron=A))
    return out


CASES = [("uint8", 8, 1), ("uint8", 16, 1), ("float32", 8, 1), ("float32", 16, 1),
         ("float32", 8, 2)]


@pytest.mark.parametrize("case", CASES)
def test_every_brick_is_the_slice_with_apron_and_edge_replication(stores, case):
    a, store = stores[case]
    B, A = case[1], case[2]
    nb = tuple(-(-(n - 1) // B) for n in SHAPE)
    assert store.nbricks == nb and store.brick == B and store.apron == A
    assert store.shape == SHAPE and store.dtype == a.dtype
    assert store.spacing == SPACING and store.origin == ORIGIN
    assert store.value_range == (float(a.min()), float(a.max()))
    assert store.nbytes_brick == (B + 1 + 2 * A) ** 3 * a.dtype.itemsize
    for index in np.ndindex(nb):
        got = store.read(*index)
        assert got.dtype == a.dtype and got.shape == (B + 1 + 2 * A,) * 3
        np.testing.assert_array_equal(got, expected_brick(a, index, B, A), err_msg=str(index))
    assert store.reads == int(np.prod(nb))
    back = store.to_volume()
    np.testing.assert_array_equal(back.array, a)
    assert back.spacing == SPACING and back.origin == ORIGIN


@pytest.mark.parametrize("case", CASES)
def test_metadata_layout(stores, case):
    a, store = stores[case]
    B, A = case[1], case[2]
    root = zarr.open_group(store.path, mode="r")
    meta = root.attrs["fieldray"]
    assert meta["version"] == 1 and meta["shape"] == list(SHAPE)
    assert meta["dtype"] == a.dtype.name and meta["spacing"] == list(SPACING)
    assert meta["origin"] == list(ORIGIN) and meta["brick"] == B and meta["apron"] == A
    assert meta["bricks"] == list(store.nbricks) and meta["bins"] == 64
    S = B + 1 + 2 * A
    assert root["bricks"].shape == (*store.nbricks, S, S, S)
    assert root["bricks"].chunks == (1, 1, 1, S, S, S)
    assert "zstd" in str(root["bricks"].compressors).lower()
    assert root["minmax"].dtype == np.float64 and root["masks"].dtype == np.uint8
    assert root["masks"].shape == (*store.nbricks, 8)
    # The plain level with OME-Zarr 0.5 metadata: what other readers open.
    np.testing.assert_array_equal(root["0"][...], a)
    assert root["0"].chunks == (B, B, B)
    ms = root.attrs["ome"]["multiscales"][0]
    assert [ax["name"] for ax in ms["axes"]] == ["z", "y", "x"]
    tr = ms["datasets"][0]["coordinateTransformations"]
    assert tr == [{"type": "scale", "scale": [2.0, 1.25, 0.5]},
                  {"type": "translation", "translation": [10.0, 4.5, -3.0]}]


@pytest.mark.parametrize("case", CASES)
def test_minmax_and_masks_against_per_cell_brute_force(stores, case):
    a, store = stores[case]
    B = case[1]
    for index in np.ndindex(store.nbricks):
        sl = tuple(slice(b * B, b * B + B + 1) for b in index)
        assert tuple(store.minmax[index]) == (float(a[sl].min()), float(a[sl].max()))
    ref = reference_masks(a, B, store.bins)
    np.testing.assert_array_equal(unpack(store.masks, store.bins), ref)
    assert not ref.all()  # the zero corner: some bricks reach one bin only


def test_masks_cover_what_interpolation_reaches_not_only_the_voxel_values(tmp_path):
    """A brick of only 0 and 255 (a checkerboard) interpolates through every
    value in between: all bins, not just the first and the last."""
    a = (np.indices((9, 9, 9)).sum(0) % 2 * 255).astype(np.uint8)
    store = write_bricked(a, tmp_path / "c.zarr", brick=8)
    bits = unpack(store.masks, 64)[0, 0, 0]
    assert bits.all()
    np.testing.assert_array_equal(unpack(store.masks, 64), reference_masks(a, 8, 64))


def trilinear(a, p):
    """Trilinear samples of ``a`` at voxel positions ``p`` (N, 3) = (z, y, x)."""
    i0 = np.minimum(np.floor(p).astype(int), np.array(a.shape) - 2)
    f = p - i0
    out = np.zeros(len(p))
    for dz in (0, 1):
        for dy in (0, 1):
            for dx in (0, 1):
                w = ((f[:, 0] if dz else 1 - f[:, 0]) * (f[:, 1] if dy else 1 - f[:, 1])
                     * (f[:, 2] if dx else 1 - f[:, 2]))
                out += w * a[i0[:, 0] + dz, i0[:, 1] + dy, i0[:, 2] + dx]
    return out


def brute_visible(a, B, tf, n=3000, seed=0):
    """Per brick: does a sampled trilinear value inside its cells (its voxels
    and ``n`` random points) get extinction or lie in an interval?"""
    rng = np.random.default_rng(seed)
    a = a.astype(np.float64)
    nb = [-(-(s - 1) // B) for s in a.shape]
    out = np.zeros(nb, bool)
    for index in np.ndindex(*nb):
        lo = np.array(index) * B
        hi = np.minimum(lo + B, np.array(a.shape) - 1)
        grid = np.stack(np.meshgrid(*[np.arange(i0, i1 + 1) for i0, i1 in zip(lo, hi, strict=True)],
                                    indexing="ij"), -1).reshape(-1, 3).astype(float)
        pts = np.concatenate([grid, lo + rng.random((n, 3)) * (hi - lo)])
        v = trilinear(a, pts)
        _, sigma = tf.evaluate(v)
        hit = (sigma > 0).any()
        for ilo, ihi, *_, op in tf.intervals:
            hit |= op > 0 and v.min() <= ihi and v.max() >= ilo
        out[index] = hit
    return out


def band_tf(lo, hi):
    """Extinction only for values in (lo, hi)."""
    m = 0.5 * (lo + hi)
    return fr.TransferFunction([(lo, 1, 1, 1, 0.0), (m, 1, 1, 1, 2.0), (hi, 1, 1, 1, 0.0)])


def test_visible_is_conservative_against_sampled_trilinear_values(stores):
    a, store = stores[("float32", 8, 1)]
    vol = fr.Volume(a, spacing=SPACING, origin=ORIGIN)
    tfs = [band_tf(0.62, 0.66), band_tf(0.05, 0.08), band_tf(0.9, 0.95),
           fr.TransferFunction.preset("fire").with_window("robust"),
           fr.TransferFunction([(0, 1, 1, 1, 0), (1, 1, 1, 1, 0)]).add_isosurface(
               0.7, (1, 1, 1), 0.5)]
    culled = 0
    for tf in tfs:
        vis = store.visible(tf)
        ref = brute_visible(a, 8, tf.resolve(vol))
        assert vis.shape == store.nbricks
        missed = ref & ~vis
        assert not missed.any(), f"{tf}: culled visible bricks {np.argwhere(missed).tolist()}"
        culled += int((~vis).sum())
    assert culled > 20  # and it does cull


def test_visible_is_exact_when_values_are_far_from_the_band(tmp_path):
    """Voxels 0 or 1 (a sphere), and a checkerboard in one corner: a brick
    shows under a band around 0.5 iff it has a 1 (its cells then reach 0.5),
    and under a band around 0.02 iff it has a 0 next to a 1. Voxel values
    alone (0 and 1) would cull every brick."""
    z, y, x = np.indices((33, 33, 33))
    a = ((x - 20) ** 2 + (y - 20) ** 2 + (z - 20) ** 2 < 64).astype(np.float32)
    a[:5, :5, :5] = np.indices((5, 5, 5)).sum(0) % 2
    store = write_bricked(a, tmp_path / "s.zarr", brick=8)
    for tf in (band_tf(0.4, 0.6), band_tf(0.1, 0.2)):
        ref = brute_visible(a, 8, tf)
        np.testing.assert_array_equal(store.visible(tf), ref)
        assert ref.any() and not ref.all()


def renderer_tables_sigma(tf, s):
    """Extinction at values ``s`` as the render core's tables give it
    (crates/fieldray/src/transfer.rs): the 4096-entry step table,
    interpolated, and the 256-entry pre-integration table, whose bilinear
    look-up of a segment in cell [v_i, v_i+1] mixes entries integrated over
    that cell (so it is > 0 where sigma is anywhere in the cell)."""
    lo, hi = tf.domain
    width = max(hi - lo, 1e-6 * max(abs(lo), 1.0))
    out = []
    for n in (4096, 256):
        v = lo + width * np.arange(n) / (n - 1)
        _, sig = tf.evaluate(v)
        f = np.clip((s - lo) * (n - 1) / width, 0, n - 1)
        i = np.minimum(f.astype(int), n - 2)
        if n == 4096:
            out.append(sig[i] + (f - i) * (sig[i + 1] - sig[i]))
        else:  # sigma anywhere in [v_i, v_i+1]: at its ends or a control point inside
            inside = [((tf.points[:, 0] >= a) & (tf.points[:, 0] <= b)
                       & (tf.points[:, 4] > 0)).any() for a, b in zip(v[i], v[i + 1],
                                                                       strict=True)]
            out.append(np.maximum(np.maximum(sig[i], sig[i + 1]), np.array(inside, float)))
    return np.maximum(*out)


def test_culling_allows_for_the_renderers_interpolated_tables(stores):
    """A bin whose values get no extinction from the exact transfer function
    may get some from the core's tables, which interpolate between entries:
    a value just below a sharp ramp (within one table entry). Such bins
    count as visible."""
    a, store = stores[("float32", 8, 1)]
    e = store.bin_edges()
    rng = np.random.default_rng(2)
    widened = 0
    for _ in range(40):
        start = e[rng.integers(1, 60)] + rng.uniform(0.0, 0.01) * (e[-1] - e[0])
        tf = fr.TransferFunction([(e[0], 1, 1, 1, 0.0), (start, 1, 1, 1, 0.0),
                                  (start + 1e-4, 1, 1, 1, 5.0), (e[-1], 1, 1, 1, 5.0)])
        vis = store.visible_bins(tf)
        for i in range(store.bins):
            s = np.linspace(e[i], e[i + 1], 101)
            if (renderer_tables_sigma(tf, s) > 0).any():
                assert vis[i], f"bin {i} culled, ramp at {start}"
            if (renderer_tables_sigma(tf, s) > 0).any() and not (tf.evaluate(s)[1] > 0).any():
                widened += 1
    assert widened > 3  # the case happens: exact sigma 0, tables' > 0


def test_brick_geometry(stores):
    a, store = stores[("uint8", 16, 1)]
    assert store.brick_voxels(0, 0, 0) == ((0, 0, 0), (16, 16, 16))
    assert store.brick_voxels(2, 1, 2) == ((32, 16, 32), (40, 28, 36))  # clipped (x, y, z)
    lo, hi = store.brick_boxes()
    assert lo.shape == hi.shape == (*store.nbricks, 3)
    for index in np.ndindex(store.nbricks):
        v0, v1 = store.brick_voxels(*index)
        np.testing.assert_allclose(lo[index], np.add(ORIGIN, np.multiply(v0, SPACING)))
        np.testing.assert_allclose(hi[index], np.add(ORIGIN, np.multiply(v1, SPACING)))
    assert store.bounds == fr.Volume(a, SPACING, ORIGIN).bounds
    with pytest.raises(ValueError, match="bz"):
        store.read(3, 0, 0)
    with pytest.raises(ValueError, match="bx"):
        store.brick_voxels(0, 0, 1.5)


def test_counters_and_lazy_load(stores, tmp_path):
    a, written = stores[("float32", 16, 1)]
    vol = fr.load(written.path)
    store = vol.bricks
    assert isinstance(store, BrickStore) and not vol.loaded
    ref = fr.Volume(a, spacing=SPACING, origin=ORIGIN)
    # All from the metadata: nothing read.
    assert vol.shape == ref.shape and vol.dtype == ref.dtype
    assert vol.spacing == ref.spacing and vol.origin == ref.origin
    assert vol.bounds == ref.bounds and vol.extent == ref.extent
    assert vol.range == ref.range and vol.robust_range == ref.robust_range
    store.visible("bands")
    assert (store.reads, store.bytes_read) == (0, 0) and not vol.loaded
    one = store.read(1, 0, 1)
    chunk = os.path.join(store.path, "bricks", "c", "1", "0", "1", "0", "0", "0")
    assert (store.reads, store.bytes_read) == (1, os.path.getsize(chunk))
    assert one.nbytes == store.nbytes_brick
    np.testing.assert_array_equal(vol.array, a)  # now read, from the bricks
    assert vol.loaded and store.reads == 1 + int(np.prod(store.nbricks))
    assert vol.array is vol.array and not vol.array.flags.writeable
    # The renderer takes it like any volume.
    cam = fr.Camera.orbit(ref, azimuth=30, elevation=20)
    lazy = fr.load(written.path)
    np.testing.assert_array_equal(fr.render(lazy, "fire", cam, (24, 16)),
                                  fr.render(ref, "fire", cam, (24, 16)))


def test_missing_and_corrupt_chunks_are_named_errors(stores, tmp_path):
    import shutil

    _, src = stores[("uint8", 8, 1)]
    path = tmp_path / "damaged.zarr"
    shutil.copytree(src.path, path)
    chunk = path / "bricks" / "c" / "1" / "2" / "3" / "0" / "0" / "0"
    assert chunk.is_file()
    store = BrickStore(path)
    store.read(1, 2, 3)
    chunk.unlink()
    with pytest.raises(OSError, match=r"damaged\.zarr.*\(1, 2, 3\).*missing"):
        store.read(1, 2, 3)
    with pytest.raises(OSError, match=r"\(1, 2, 3\)"):
        store.to_volume()
    corrupt = path / "bricks" / "c" / "0" / "1" / "1" / "0" / "0" / "0"
    corrupt.write_bytes(b"\x00not zstd" * 7)
    reads = store.reads
    with pytest.raises(fr.FormatError, match=r"damaged\.zarr.*\(0, 1, 1\).*corrupt"):
        store.read(0, 1, 1)
    assert store.reads == reads  # failed reads are not counted


def test_bricks_of_fill_value_are_stored(tmp_path):
    """A brick of zeros (the fill value, which zarr skips by default) is
    written, so reading it is no 'missing chunk' error."""
    a = np.zeros((20, 20, 20), np.uint16)
    a[15:, 15:, 15:] = 7
    store = write_bricked(a, tmp_path / "z.zarr", brick=8)
    np.testing.assert_array_equal(store.read(0, 0, 0), 0)
    np.testing.assert_array_equal(store.to_volume().array, a)


def test_raw_file_is_read_through_memmap_in_bounded_memory(tmp_path, monkeypatch):
    shape = (2048, 64, 128)  # 16 MiB
    rng = np.random.default_rng(5)
    a = rng.integers(0, 200, shape, dtype=np.uint8)
    a[:, :, :64] = 0
    raw = tmp_path / "big_128x64x2048_uint8.raw"
    a.tofile(raw)

    def refuse(*args, **kw):
        raise AssertionError("the raw file was read whole")
    monkeypatch.setattr(np, "fromfile", refuse)
    monkeypatch.setattr(fr.io, "_load_raw", refuse)
    tracemalloc.start()
    try:
        store = write_bricked(raw, tmp_path / "big.zarr", brick=32, spacing=(1, 2, 3),
                              plain=False)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < a.nbytes / 4, f"peak {peak} bytes for a {a.nbytes}-byte file"
    assert store.spacing == (1.0, 2.0, 3.0)
    for index in ((0, 0, 0), (40, 1, 3), (63, 1, 1)):
        np.testing.assert_array_equal(store.read(*index), expected_brick(a, index, 32, 1))
    np.testing.assert_array_equal(store.to_volume().array, a)
    assert store.robust_range == fr.Volume(a).robust_range


def test_big_endian_raw_and_npy_memmap(tmp_path):
    a = sample_array(np.float32)
    a.astype(">f4").tofile(tmp_path / "b.raw")
    s = write_bricked(tmp_path / "b.raw", tmp_path / "b.zarr", brick=16, shape=SHAPE,
                      dtype="float32", byteorder="big")
    np.testing.assert_array_equal(s.to_volume().array, a)
    np.save(tmp_path / "v.npy", a.astype(np.float64))  # converted to float32, as Volume does
    s = write_bricked(tmp_path / "v.npy", tmp_path / "v.zarr", brick=16)
    assert s.dtype == np.float32
    np.testing.assert_array_equal(s.to_volume().array, a)


@pytest.mark.parametrize("name", ["marschner_lobb", "hydrogen"])
@pytest.mark.parametrize("dtype", [np.float32, np.uint8])
def test_slab_form_equals_the_whole_volume_function(name, dtype, monkeypatch, tmp_path):
    whole = datasets.BUILTIN[name](33, dtype=dtype)
    monkeypatch.setattr(datasets, "_ROWS_VOXELS", 2 * 33 * 33)  # two rows at a time
    field = datasets.SLABS[name](33, dtype=dtype)
    assert field.shape == whole.shape and field.spacing == whole.spacing
    assert field.origin == whole.origin
    for z0, z1 in ((0, 33), (5, 6), (7, 20), (30, 33)):
        np.testing.assert_array_equal(field(z0, z1), whole.array[z0:z1])
    store = write_bricked(field, tmp_path / "f.zarr", brick=8)
    np.testing.assert_array_equal(store.to_volume().array, whole.array)
    assert store.spacing == whole.spacing and store.origin == whole.origin
    if name == "hydrogen":
        assert whole.array.max() == (1.0 if dtype == np.float32 else 255)


def test_cli_converts_an_analytic_dataset_slab_by_slab(tmp_path, monkeypatch):
    """dataset:marschner_lobb:N never builds the whole volume: the
    whole-volume function is not called and the peak stays far below it."""
    def refuse(*args, **kw):
        raise AssertionError("the whole volume was generated")
    monkeypatch.setitem(datasets.BUILTIN, "marschner_lobb", refuse)
    monkeypatch.setattr(datasets, "marschner_lobb", refuse)
    out = tmp_path / "ml.zarr"
    tracemalloc.start()
    try:
        assert main(["convert", "dataset:marschner_lobb:320", str(out), "--brick", "32",
                     "--no-plain", "-q"]) == 0
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    nbytes = 320 ** 3 * 4
    assert peak < nbytes / 4, f"peak {peak} bytes for a {nbytes}-byte volume"
    store = BrickStore(out)
    assert store.shape == (320, 320, 320) and store.nbricks == (10, 10, 10)
    field = datasets.marschner_lobb_slabs(320)
    np.testing.assert_array_equal(store.read(3, 1, 4)[1:34, 1:34, 1:34],
                                  field(96, 129)[:, 32:65, 128:161])


def test_sides_that_are_whole_multiples_of_the_brick(tmp_path):
    """n − 1 a multiple of B on every axis: the last voxel row is the shared
    top border of the last brick, and in the plain array too."""
    a = sample_array(np.uint8, shape=(17, 33, 25))
    store = write_bricked(a, tmp_path / "m.zarr", brick=8)
    assert store.nbricks == (2, 4, 3)
    for index in np.ndindex(store.nbricks):
        np.testing.assert_array_equal(store.read(*index), expected_brick(a, index, 8, 1))
    np.testing.assert_array_equal(store.to_volume().array, a)
    np.testing.assert_array_equal(zarr.open_group(store.path, mode="r")["0"][...], a)


def test_slab_generator_callable(tmp_path):
    a = sample_array(np.float32)
    calls = []

    def gen(z0, z1):
        calls.append((z0, z1))
        return a[z0:z1].astype(np.float64)
    store = write_bricked(gen, tmp_path / "g.zarr", brick=8, shape=SHAPE, dtype=np.float64,
                          spacing=SPACING)
    np.testing.assert_array_equal(store.to_volume().array, a)
    assert max(z1 - z0 for z0, z1 in calls) <= 8 + 1 + 2  # a brick layer and its apron
    with pytest.raises(TypeError, match="shape"):
        write_bricked(gen, tmp_path / "h.zarr")
    with pytest.raises(ValueError, match="rows 0:10 have shape"):
        write_bricked(lambda z0, z1: a[:2], tmp_path / "h.zarr", brick=8, shape=SHAPE,
                      dtype=np.float32)

    def nan(z0, z1):
        s = a[z0:z1].copy()
        s[0, 1, 2] = np.nan
        return s
    with pytest.raises(ValueError, match=r"source: expected finite.*\[z, y, x\] = \(0, 1, 2\)"):
        write_bricked(nan, tmp_path / "n.zarr", brick=8, shape=SHAPE, dtype=np.float32)


def test_bad_arguments(tmp_path):
    a = sample_array(np.uint8)
    for brick in (1, 0, 8.0, "8", True):
        with pytest.raises(ValueError, match="brick"):
            write_bricked(a, tmp_path / "x.zarr", brick=brick)
    for apron in (0, 3, 1.0):
        with pytest.raises(ValueError, match="apron"):
            write_bricked(a, tmp_path / "x.zarr", apron=apron)
    with pytest.raises(ValueError, match="bins"):
        write_bricked(a, tmp_path / "x.zarr", bins=12)
    with pytest.raises(TypeError, match="source"):
        write_bricked({"a": 1}, tmp_path / "x.zarr")
    write_bricked(a, tmp_path / "x.zarr", brick=16)
    with pytest.raises(FileExistsError, match="x.zarr"):
        write_bricked(a, tmp_path / "x.zarr", brick=16)
    b = sample_array(np.uint8, seed=9)
    write_bricked(b, tmp_path / "x.zarr", brick=8, overwrite=True)
    np.testing.assert_array_equal(BrickStore(tmp_path / "x.zarr").to_volume().array, b)
    (tmp_path / "notes").mkdir()
    with pytest.raises(FileExistsError, match="not a Zarr store"):
        write_bricked(a, tmp_path / "notes", overwrite=True)
    assert (tmp_path / "notes").is_dir()
    with pytest.raises(fr.FormatError, match="not a readable fieldray bricked store"):
        BrickStore(tmp_path / "notes")


def test_an_interrupted_write_leaves_nothing(tmp_path):
    a = sample_array(np.float32)

    def failing(exc):
        def gen(z0, z1):
            if z0 > 10:
                raise exc
            return a[z0:z1]
        return gen
    for exc in (RuntimeError("disk on fire"), KeyboardInterrupt()):
        with pytest.raises(type(exc)):
            write_bricked(failing(exc), tmp_path / "out.zarr", brick=8, shape=SHAPE,
                          dtype=np.float32)
        assert os.listdir(tmp_path) == []
    # Replacing a store: the old one survives a failed write untouched.
    write_bricked(a, tmp_path / "out.zarr", brick=8)
    with pytest.raises(RuntimeError):
        write_bricked(failing(RuntimeError("again")), tmp_path / "out.zarr", brick=16,
                      shape=SHAPE, dtype=np.float32, overwrite=True)
    assert os.listdir(tmp_path) == ["out.zarr"]
    old = BrickStore(tmp_path / "out.zarr")
    assert old.brick == 8
    np.testing.assert_array_equal(old.to_volume().array, a)


def test_progress_per_layer(tmp_path):
    seen = []
    store = write_bricked(sample_array(np.uint8), tmp_path / "p.zarr", brick=8,
                          progress=lambda done, total: seen.append((done, total)))
    n = 2 * store.nbricks[0]
    assert seen == [(i, n) for i in range(1, n + 1)]


def test_save_and_load_zarr(tmp_path):
    vol = fr.Volume(sample_array(np.float32), spacing=SPACING, origin=ORIGIN)
    fr.save(vol, tmp_path / "s.zarr")
    fr.save(vol, tmp_path / "s.zarr")  # replaced, like any other format
    back = fr.load(tmp_path / "s.zarr")
    assert back.bricks.brick == 128 and back.bricks.nbricks == (1, 1, 1)
    np.testing.assert_array_equal(back.array, vol.array)
    # A hint overrides the geometry, as for other formats.
    assert fr.load(tmp_path / "s.zarr", spacing=(1, 1, 1)).spacing == (1.0, 1.0, 1.0)
    # Re-bricking a loaded store reads its bricks a slab at a time (its one
    # brick once per new layer), never the dense volume.
    lazy = fr.load(tmp_path / "s.zarr")
    again = write_bricked(lazy, tmp_path / "t.zarr", brick=8)
    assert not lazy.loaded and lazy.bricks.reads == again.nbricks[0]
    np.testing.assert_array_equal(again.to_volume().array, vol.array)
    assert again.spacing == SPACING


def test_plain_zarr_of_other_tools_loads_densely(tmp_path):
    a = sample_array(np.float32)
    zarr.create_array(str(tmp_path / "root.zarr"), data=a, chunks=(16, 16, 16))
    v = fr.load(tmp_path / "root.zarr")
    assert v.bricks is None and v.loaded and v.spacing == (1.0, 1.0, 1.0)
    np.testing.assert_array_equal(v.array, a)
    # OME-Zarr 0.5 with (t, c, z, y, x) axes of size 1 and a multiscale-level scale.
    g = zarr.open_group(str(tmp_path / "ome.zarr"), mode="w", zarr_format=3)
    g.create_array("0", data=a[None, None], chunks=(1, 1, 16, 16, 16))
    g.attrs["ome"] = {"version": "0.5", "multiscales": [{
        "axes": [{"name": "t", "type": "time"}, {"name": "c", "type": "channel"},
                 {"name": "z", "type": "space"}, {"name": "y", "type": "space"},
                 {"name": "x", "type": "space"}],
        "datasets": [{"path": "0", "coordinateTransformations": [
            {"type": "scale", "scale": [1, 1, 4.0, 2.5, 1.0]},
            {"type": "translation", "translation": [0, 0, 1.0, 2.0, 3.0]}]}],
        "coordinateTransformations": [{"type": "scale", "scale": [1, 1, 0.5, 0.5, 0.5]}]}]}
    v = fr.load(tmp_path / "ome.zarr")
    assert v.spacing == (0.5, 1.25, 2.0) and v.origin == (1.5, 1.0, 0.5)
    np.testing.assert_array_equal(v.array, a)
    # ... and a fieldray store opened as plain OME-Zarr by the same reader.
    write_bricked(fr.Volume(a, SPACING, ORIGIN), tmp_path / "f.zarr", brick=16)
    arr, spacing, origin = fr.io.open_zarr_array(str(tmp_path / "f.zarr"))
    assert spacing == SPACING and origin == ORIGIN
    np.testing.assert_array_equal(arr[0:SHAPE[0]], a)
    # Streamed into a bricked store.
    s = write_bricked(tmp_path / "ome.zarr", tmp_path / "g.zarr", brick=8)
    assert s.spacing == (0.5, 1.25, 2.0)
    np.testing.assert_array_equal(s.to_volume().array, a)


def test_as_store(tmp_path):
    a = sample_array(np.uint8)
    s = bricks.as_store(fr.Volume(a), brick=8)
    folder = os.path.dirname(s.path)
    np.testing.assert_array_equal(s.to_volume().array, a)
    assert bricks.as_store(s) is s
    assert bricks.as_store(s.path).path == s.path
    del s
    import gc
    gc.collect()
    assert not os.path.exists(folder)


def test_cli_convert(tmp_path, capsys):
    a = sample_array(np.uint8)
    raw = tmp_path / "v.raw"
    a.tofile(raw)
    out = tmp_path / "v.zarr"
    nx, ny, nz = SHAPE[2], SHAPE[1], SHAPE[0]
    assert main(["convert", str(raw), str(out), "--shape", f"{nx}x{ny}x{nz}", "--dtype",
                 "uint8", "--spacing", "0.5,1.25,2", "--brick", "8", "--apron", "2",
                 "--bins", "16", "--no-plain"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 1
    assert "100 bricks" in lines[0] and "on disk" in lines[0] and "constant" in lines[0]
    s = BrickStore(out)
    assert (s.brick, s.apron, s.bins, s.spacing) == (8, 2, 16, SPACING)
    assert "0" not in zarr.open_group(str(out), mode="r")
    np.testing.assert_array_equal(s.to_volume().array, a)
    assert main(["convert", str(raw), str(out), "--shape", f"{nx}x{ny}x{nz}", "--dtype",
                 "uint8"]) == 2
    assert "--overwrite" in capsys.readouterr().err
    assert main(["convert", str(raw), str(out), "--shape", f"{nx}x{ny}x{nz}", "--dtype",
                 "uint8", "--overwrite", "-q"]) == 0
    assert capsys.readouterr().out == "" and BrickStore(out).brick == 128
    assert main(["convert", "dataset:hydrogen:20", str(tmp_path / "h.zarr"), "--brick",
                 "8", "-q"]) == 0
    np.testing.assert_array_equal(fr.load(tmp_path / "h.zarr").array,
                                  datasets.hydrogen(20).array)
    assert main(["convert", str(raw), str(tmp_path / "y.zarr"), "--bins", "12"]) == 2
    assert "--bins" in capsys.readouterr().err
    assert main(["convert", str(raw), str(tmp_path / "y.zarr")]) == 2
    assert "INPUT" in capsys.readouterr().err and not (tmp_path / "y.zarr").exists()
    assert main(["convert", "--help"]) == 0
    assert "--brick" in capsys.readouterr().out
