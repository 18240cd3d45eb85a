# SPDX-License-Identifier: GPL-3.0-or-later
"""The safe weights format: round trips, and every kind of damage gives a clear error."""

import json
import os
import struct

import numpy as np
import pytest

from model_runtime import weights
from model_runtime.config import expected_shapes, preset
from model_runtime.errors import S2AGInputError
from model_runtime.skeleton import TED_MEAN_DIR_VEC, TED_MEAN_POSE, convention
from model_runtime.weights import ModelBundle, load_bundle, save_bundle, write_safetensors


def random_tensors(cfg, part, rng):
    out = {}
    for key, shape in expected_shapes(cfg, part).items():
        if key.endswith("num_batches_tracked"):
            out[key] = np.array(rng.integers(0, 100), dtype=np.int64)
        else:
            out[key] = rng.standard_normal(shape).astype(np.float32)
    return out


def make_bundle(cfg, seed=0, with_discriminator=True):
    rng = np.random.default_rng(seed)
    return ModelBundle(
        config=cfg,
        generator=random_tensors(cfg, "generator", rng),
        discriminator=random_tensors(cfg, "discriminator", rng) if with_discriminator else None,
        vocab=["<PAD>", "<SOS>", "<EOS>", "<UNK>"] + [f"w{i}" for i in range(cfg.n_words - 4)],
        speakers=[f"speaker {i}" for i in range(cfg.n_speakers)],
        mean_dir_vec=TED_MEAN_DIR_VEC.copy(),
        mean_pose=TED_MEAN_POSE.copy(),
        skeleton=convention(),
        provenance={"source": "test", "training data": "none", "licence": "GPL-3.0-or-later",
                    "command": "pytest", "data hash": "0" * 64, "date": "2024-01-01"},
    )


def assert_bundles_equal(a, b):
    assert a.config == b.config
    for part in ("generator", "discriminator"):
        ta, tb = getattr(a, part), getattr(b, part)
        if ta is None:
            assert tb is None
            continue
        assert set(ta) == set(tb)
        for key in ta:
            assert tb[key].dtype == ta[key].dtype, key
            np.testing.assert_array_equal(tb[key], ta[key], err_msg=key)
    assert (a.vocab, a.speakers, a.skeleton, a.provenance) == (
        b.vocab, b.speakers, b.skeleton, b.provenance)
    np.testing.assert_array_equal(a.mean_dir_vec, b.mean_dir_vec)
    np.testing.assert_array_equal(a.mean_pose, b.mean_pose)


SMALL = preset("compact", n_words=12, n_speakers=3)


@pytest.fixture(scope="module")
def small_bundle():
    return make_bundle(SMALL)


@pytest.fixture()
def saved(tmp_path, small_bundle):
    return save_bundle(small_bundle, tmp_path / "model.safetensors")


# --------------------------------------------------------------------------- round trips

@pytest.mark.parametrize("name", ["paper", "compact"])
def test_round_trip(tmp_path, name):
    bundle = make_bundle(preset(name, n_words=10, n_speakers=4))
    path = save_bundle(bundle, tmp_path / f"{name}.safetensors")
    loaded = load_bundle(path)
    assert_bundles_equal(bundle, loaded)
    gru = loaded.generator["gru.weight_ih_l0"]
    assert gru.dtype == np.float32 and gru.flags.writeable
    assert loaded.mean_dir_vec.dtype == np.float32 and loaded.mean_pose.shape == (30,)
    assert list(tmp_path.iterdir()) == [path]  # no temp file left


def test_round_trip_without_discriminator(tmp_path):
    bundle = make_bundle(SMALL, with_discriminator=False)
    loaded = load_bundle(save_bundle(bundle, tmp_path / "g.safetensors"))
    assert loaded.discriminator is None
    assert_bundles_equal(bundle, loaded)


def test_file_layout_is_safetensors(saved):
    """8-byte little-endian length, JSON header, our metadata as one string."""
    raw = saved.read_bytes()
    (n,) = struct.unpack("<Q", raw[:8])
    header = json.loads(raw[8:8 + n])
    assert (8 + n) % 8 == 0
    meta = header.pop("__metadata__")
    assert set(meta) == {"s2ag"}
    parsed = json.loads(meta["s2ag"])
    assert parsed["format"] == "s2ag-weights" and parsed["format_version"] == 1
    assert {"config", "vocab", "speakers", "skeleton", "mean_dir_vec", "mean_pose",
            "provenance"} <= set(parsed)
    assert all(k.startswith(("generator/", "discriminator/")) for k in header)
    assert header["generator/gru.bias_hh_l0"]["dtype"] == "F32"
    assert header["generator/aff_encoder.batch_norm1.num_batches_tracked"] == {
        "dtype": "I64", "shape": [], "data_offsets": header[
            "generator/aff_encoder.batch_norm1.num_batches_tracked"]["data_offsets"]}
    assert max(e["data_offsets"][1] for e in header.values()) == len(raw) - 8 - n


def test_official_safetensors_reads_our_file(saved, tmp_path):
    from safetensors.numpy import load_file, save_file  # a test dependency (Makefile)
    tensors = load_file(str(saved))
    ours, _ = weights.read_safetensors(saved)
    assert set(tensors) == set(ours)
    for k, v in tensors.items():
        np.testing.assert_array_equal(v, ours[k])
    # and files the official writer makes are read by ours
    other = tmp_path / "official.safetensors"
    save_file({"a": np.arange(6, dtype=np.float32).reshape(2, 3)}, str(other),
              metadata={"k": "v"})
    read, meta = weights.read_safetensors(other)
    np.testing.assert_array_equal(read["a"], np.arange(6, dtype=np.float32).reshape(2, 3))
    assert meta == {"k": "v"}


# --------------------------------------------------------------------------- saving

def test_no_overwrite_without_flag(saved, small_bundle):
    before = saved.read_bytes()
    with pytest.raises(S2AGInputError, match="overwrite"):
        save_bundle(small_bundle, saved)
    assert saved.read_bytes() == before
    other = make_bundle(SMALL, seed=1)
    save_bundle(other, saved, overwrite=True)
    assert_bundles_equal(other, load_bundle(saved))


def _bad_shape(b):
    b.generator["gru.weight_ih_l0"] = b.generator["gru.weight_ih_l0"][:, :-1]


def _nan(b):
    b.generator["out.2.bias"] = b.generator["out.2.bias"].copy()
    b.generator["out.2.bias"][0] = np.nan


def _missing(b):
    del b.generator["out.2.bias"]


def _alias(b):
    b.generator["text_encoder.tcn.network.0.net.0.bias"] = b.generator[
        "text_encoder.tcn.network.0.conv1.bias"]


def _short_vocab(b):
    b.vocab = b.vocab[:-1]


def _mean(b):
    b.mean_dir_vec = np.zeros(26, np.float32)


def _not_json(b):
    b.provenance = {"source": object()}


@pytest.mark.parametrize("damage, words", [
    (_bad_shape, "wrong shapes"), (_nan, "NaN"), (_missing, "missing"),
    (_alias, "TCN aliases"), (_short_vocab, "vocab"), (_mean, "mean_dir_vec"),
    (_not_json, "JSON"),
])
def test_invalid_bundle_is_not_saved(tmp_path, damage, words):
    bundle = make_bundle(SMALL)
    damage(bundle)
    with pytest.raises(S2AGInputError, match=words):
        save_bundle(bundle, tmp_path / "bad.safetensors")
    assert list(tmp_path.iterdir()) == []


def test_failed_write_leaves_no_file(tmp_path, small_bundle, monkeypatch):
    def broken_replace(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(weights.os, "replace", broken_replace)
    with pytest.raises(OSError):
        save_bundle(small_bundle, tmp_path / "model.safetensors")
    assert list(tmp_path.iterdir()) == []


def test_missing_folder(tmp_path, small_bundle):
    with pytest.raises(S2AGInputError, match="does not exist"):
        save_bundle(small_bundle, tmp_path / "nowhere" / "model.safetensors")


# --------------------------------------------------------------------------- damaged files

def split_file(path):
    raw = path.read_bytes()
    (n,) = struct.unpack("<Q", raw[:8])
    return json.loads(raw[8:8 + n]), raw[8 + n:]


def join_file(path, header, data):
    text = json.dumps(header).encode()
    path.write_bytes(struct.pack("<Q", len(text)) + text + data)


def rewrite(path, change):
    header, data = split_file(path)
    data = change(header, data) or data
    join_file(path, header, data)


def load_error(path) -> str:
    with pytest.raises(S2AGInputError) as info:
        load_bundle(path)
    message = str(info.value)
    assert str(path) in message
    return message


def test_missing_file(tmp_path):
    assert "no such file" in load_error(tmp_path / "absent.safetensors")


@pytest.mark.parametrize("content, words", [
    (b"", "not a weights file"),
    (b"\x01\x02", "not a weights file"),
    (struct.pack("<Q", 10 ** 6) + b"{}", "its header length"),
    (struct.pack("<Q", 4) + b"abcd", "no JSON header"),
    (struct.pack("<Q", 4) + b"{abc", "not valid JSON"),
    (struct.pack("<Q", 2) + b"[]", "no JSON header"),
    (b"PK\x03\x04" + b"\x00" * 60, "not a weights file"),
])
def test_not_a_weights_file(tmp_path, content, words):
    path = tmp_path / "x.safetensors"
    path.write_bytes(content)
    assert words in load_error(path)


def test_truncated(saved):
    saved.write_bytes(saved.read_bytes()[:-100])
    assert "truncated" in load_error(saved)


def test_stray_bytes(saved):
    saved.write_bytes(saved.read_bytes() + b"\0" * 8)
    assert "stray bytes" in load_error(saved)


def _first_two(header):
    names = sorted((k for k in header if k != "__metadata__"),
                   key=lambda k: header[k]["data_offsets"][0])
    return header[names[0]], header[names[1]]


def _overlap(header, data):
    first, second = _first_two(header)
    second["data_offsets"] = [o - 4 for o in second["data_offsets"]]


def _same_bytes(header, data):
    """Two tensors claiming the same bytes (and the first tensor's bytes unclaimed)."""
    first, second = _first_two(header)
    first.update(dtype=second["dtype"], shape=second["shape"],
                 data_offsets=list(second["data_offsets"]))


def _gap(header, data):
    for entry in header.values():
        if "data_offsets" in entry:
            entry["data_offsets"] = [o + 8 for o in entry["data_offsets"]]
    return b"\0" * 8 + data


def _unknown_dtype(header, data):
    _first_two(header)[0]["dtype"] = "C64"


def _byte_count(header, data):
    entry = next(e for k, e in header.items() if k.endswith("gru.weight_hh_l0"))
    entry["shape"] = [entry["shape"][0], entry["shape"][1] + 1]


def _bad_entry(header, data):
    _first_two(header)[0]["shape"] = "big"


def _bad_metadata_type(header, data):
    header["__metadata__"]["s2ag"] = 5


@pytest.mark.parametrize("change, words", [
    (_overlap, "overlap"), (_same_bytes, "overlap"), (_gap, "gap"),
    (_unknown_dtype, "unknown dtype"), (_byte_count, "mismatch"),
    (_bad_entry, "malformed"), (_bad_metadata_type, "strings"),
])
def test_damaged_header(saved, change, words):
    rewrite(saved, change)
    assert words in load_error(saved)


def bundle_parts(bundle):
    tensors = {f"generator/{k}": v for k, v in bundle.generator.items()}
    tensors.update({f"discriminator/{k}": v for k, v in bundle.discriminator.items()})
    return tensors, weights._metadata_of(bundle)


def _drop_tensor(t, m):
    del t["generator/out.2.bias"]


def _extra_tensor(t, m):
    t["generator/extra.weight"] = np.zeros(3, np.float32)


def _foreign_prefix(t, m):
    t["optimizer/state"] = np.zeros(3, np.float32)


def _reshape_tensor(t, m):
    t["discriminator/out.weight"] = np.zeros((2, 32), np.float32)


def _inf_tensor(t, m):
    t["generator/out.0.bias"] = np.full(64, np.inf, np.float32)


def _vocab_length(t, m):
    m["vocab"] = m["vocab"][:-2]


def _speakers_length(t, m):
    m["speakers"] = m["speakers"] + ["extra"]


def _vocab_type(t, m):
    m["vocab"] = list(range(len(m["vocab"])))


def _mean_length(t, m):
    m["mean_pose"] = m["mean_pose"][:-1]


def _mean_values(t, m):
    m["mean_dir_vec"] = ["a"] * 27


def _version(t, m):
    m["format_version"] = 2


def _format(t, m):
    m["format"] = "something-else"


def _config_key(t, m):
    m["config"]["n_heads"] = 3


def _config_value(t, m):
    m["config"]["gru_hidden"] = 100


def _provenance(t, m):
    m["provenance"] = "me"


@pytest.mark.parametrize("change, words", [
    (_drop_tensor, "missing 1 tensors (out.2.bias)"), (_extra_tensor, "unexpected tensors"),
    (_foreign_prefix, "unexpected tensor 'optimizer/state'"),
    (_reshape_tensor, "discriminator weights do not fit"), (_inf_tensor, "NaN or Inf"),
    (_vocab_length, "vocab has 10 entries"), (_speakers_length, "speakers has 4 entries"),
    (_vocab_type, "vocab must be a list of strings"), (_mean_length, "mean_pose"),
    (_mean_values, "mean_dir_vec"), (_version, "update the add-on"),
    (_format, "format"), (_config_key, "unknown keys"), (_config_value, "wrong shapes"),
    (_provenance, "provenance"),
])
def test_inconsistent_content(tmp_path, small_bundle, change, words):
    tensors, meta = bundle_parts(small_bundle)
    meta = json.loads(json.dumps(meta))
    change(tensors, meta)
    path = write_safetensors(tmp_path / "m.safetensors", tensors, meta)
    assert words in load_error(path)


def test_plain_safetensors_without_our_metadata(tmp_path):
    path = write_safetensors(tmp_path / "m.safetensors", {"a": np.zeros(2, np.float32)}, {})
    header, data = split_file(path)
    header["__metadata__"] = {"format": "pt"}
    join_file(path, header, data)
    assert "without S2AG metadata" in load_error(path)


def write_raw(path, entries: dict, metadata: dict):
    """A safetensors writer independent of ours, for dtypes our writer never emits."""
    header, chunks, offset = {}, [], 0
    for name, (dtype_name, arr) in entries.items():
        raw = arr.tobytes()
        header[name] = {"dtype": dtype_name, "shape": list(arr.shape),
                        "data_offsets": [offset, offset + len(raw)]}
        chunks.append(raw)
        offset += len(raw)
    header["__metadata__"] = {"s2ag": json.dumps(metadata)}
    join_file(path, header, b"".join(chunks))


def test_other_dtypes_are_converted(tmp_path, small_bundle):
    tensors, meta = bundle_parts(small_bundle)
    codes = {np.dtype("<f8"): "F64", np.dtype("<f2"): "F16", np.dtype("<i4"): "I32"}
    entries = {}
    for i, (name, arr) in enumerate(sorted(tensors.items())):
        if name.endswith("num_batches_tracked"):
            entries[name] = ("I32", arr.astype("<i4"))
        else:
            wide = [np.dtype("<f8"), np.dtype("<f2"), np.dtype("<f4")][i % 3]
            entries[name] = (codes.get(wide, "F32"), arr.astype(wide))
    path = tmp_path / "mixed.safetensors"
    write_raw(path, entries, json.loads(json.dumps(meta)))
    loaded = load_bundle(path)
    for name, (_, arr) in entries.items():
        part, key = name.split("/", 1)
        got = getattr(loaded, part)[key]
        assert got.dtype == (np.int64 if "num_batches" in key else np.float32)
        np.testing.assert_array_equal(got, arr.astype(got.dtype))


def test_bf16_is_read(tmp_path):
    values = np.array([1.0, -2.5, 3.140625], np.float32)
    bf16 = (values.view(np.uint32) >> 16).astype("<u2")
    path = tmp_path / "b.safetensors"
    write_raw(path, {"x": ("BF16", bf16)}, {})
    tensors, _ = weights.read_safetensors(path)
    np.testing.assert_array_equal(tensors["x"], values)


def test_check_tensors_reports_problems():
    cfg = SMALL
    tensors = random_tensors(cfg, "generator", np.random.default_rng(0))
    weights.check_tensors(cfg, tensors, "generator")
    tensors["gru.bias_hh_l0"] = tensors["gru.bias_hh_l0"].astype(np.int64)
    with pytest.raises(S2AGInputError, match="gru.bias_hh_l0 has dtype int64"):
        weights.check_tensors(cfg, tensors, "generator")


def test_loads_under_read_only_folder(tmp_path, small_bundle):
    path = save_bundle(small_bundle, tmp_path / "m.safetensors")
    os.chmod(path, 0o444)
    assert_bundles_equal(small_bundle, load_bundle(path))


def test_a_style_is_found_by_index_or_name_and_a_missing_one_is_an_error():
    from model_runtime.untrained import untrained_bundle
    from model_runtime.weights import style_index
    bundle = untrained_bundle("hello there", n_speakers=3)
    assert style_index(bundle) == 0
    assert style_index(bundle, 2) == style_index(bundle, "2") == 2
    assert style_index(bundle, "untrained style 1") == 1
    for missing in (3, "9", "no such style", ""):
        with pytest.raises(S2AGInputError, match="no style") as err:
            style_index(bundle, missing)
        assert "untrained style 0" in str(err.value) and "index 0-2" in str(err.value)
