# SPDX-License-Identifier: GPL-3.0-or-later
"""Importing the authors' torch checkpoints without torch, and refusing malicious pickles."""

import argparse
import collections
import json
import os
import pickle
import sys
import types
import zipfile

import numpy as np
import pytest
import torch  # the tests write checkpoints with torch.save, as the authors did

from model_runtime import checkpoint_import as ci
from model_runtime.config import expected_shapes, preset, tcn_aliases
from model_runtime.errors import S2AGInputError
from model_runtime.skeleton import TED_MEAN_DIR_VEC, TED_MEAN_POSE
from model_runtime.weights import load_bundle, save_bundle
from support import allowed_globals


N_WORDS, N_SPEAKERS = 20, 5
WORDS = [f"word{i}" for i in range(N_WORDS - 4)]
VIDS = ["vid_a", "vid_b", "vid_c", "vid_d"]


# --------------------------------------------------------------------------- fakes of the repos

class _ReferenceVocab:
    """Behaves like utils/vocab.py (S2AG) and model/vocab.py (GTC) for what we read."""

    def __init__(self, name, insert_default_tokens=True):
        self.name = name
        self.trimmed = False
        self.word_embedding_weights = None
        self.word2index, self.word2count = {}, {}
        self.index2word = ({0: "<PAD>", 1: "<SOS>", 2: "<EOS>", 3: "<UNK>"}
                           if insert_default_tokens else {3: "<UNK>"})
        self.n_words = len(self.index2word)

    def index_word(self, word):
        self.word2index[word] = self.n_words
        self.word2count[word] = 1
        self.index2word[self.n_words] = word
        self.n_words += 1


@pytest.fixture()
def vocab_classes(monkeypatch):
    """Fake `utils.vocab` and `model.vocab` modules, so pickles name the repos' classes."""
    classes = {}
    for module_name in ("utils.vocab", "model.vocab"):
        package, _, _ = module_name.partition(".")
        cls = type("Vocab", (_ReferenceVocab,), {"__module__": module_name})
        module = types.ModuleType(module_name)
        module.Vocab = cls
        monkeypatch.setitem(sys.modules, package, types.ModuleType(package))
        monkeypatch.setitem(sys.modules, module_name, module)
        classes[module_name] = cls
    return classes


def make_vocabs(cls, embedding=None):
    lang = cls("words")
    for w in WORDS:
        lang.index_word(w)
    lang.word_embedding_weights = embedding
    speakers = cls("vid", insert_default_tokens=False)  # as the repos build it
    for v in VIDS:
        speakers.index_word(v)
    return lang, speakers


EXPECTED_VOCAB = ["<PAD>", "<SOS>", "<EOS>", "<UNK>"] + WORDS
# The repos' speaker Vocab starts counting at 1, so id 0 is never a video.
EXPECTED_SPEAKERS = ["<unused 0>"] + VIDS


@pytest.fixture(scope="module")
def fixture_params(reference_dir):
    data = np.load(reference_dir / "s2ag_parity.npz")
    gen = {k[len("param/"):]: data[k] for k in data.files if k.startswith("param/")}
    dis = {k[len("disc_param/"):]: data[k] for k in data.files if k.startswith("disc_param/")}
    return gen, dis


def torch_state_dict(arrays: dict, aliases: dict = None) -> collections.OrderedDict:
    """As nn.Module.state_dict(): the TCN aliases share their tensor with the canonical key."""
    aliases = aliases or {}
    out = collections.OrderedDict()
    for key, value in arrays.items():
        out[key] = torch.from_numpy(np.array(value))
    for alias, canon in aliases.items():
        if alias in out:
            out[alias] = out[canon]
    return out


def gtc_args():
    return argparse.Namespace(
        name="multimodal_context", n_poses=34, n_pre_poses=4, dropout_prob=0.3,
        train_data_path=["data/ted_dataset/lmdb_train"],
        mean_dir_vec=[list(map(float, TED_MEAN_DIR_VEC + 0.5))],  # configargparse nests lists
        mean_pose=[list(map(float, TED_MEAN_POSE))],
    )


def save_reference_checkpoint(tmp_path, layout, legacy, gen, dis, classes):
    """Write a checkpoint as processor_v2.py (s2ag) or scripts/train.py (gtc) would."""
    cfg = preset("paper")
    state = torch_state_dict(gen, tcn_aliases(cfg))
    disc = torch_state_dict(dis)
    zip_format = {"_use_new_zipfile_serialization": not legacy}
    path = tmp_path / f"{layout}_{'legacy' if legacy else 'zip'}.bin"
    extra = {}
    if layout == "s2ag":
        torch.save({"gen_model_dict": state, "dis_model_dict": disc}, path, **zip_format)
        lang, speakers = make_vocabs(classes["utils.vocab"],
                                     gen["text_encoder.embedding.weight"].copy())
        extra["vocab_path"] = tmp_path / "vocab_cache.pkl"
        extra["speakers_path"] = tmp_path / "lmdb_train_s2ag_speaker_model.pkl"
        extra["vocab_path"].write_bytes(pickle.dumps(lang))
        extra["speakers_path"].write_bytes(pickle.dumps(speakers))
    else:
        lang, speakers = make_vocabs(classes["model.vocab"],
                                     gen["text_encoder.embedding.weight"].copy())
        torch.save({"args": gtc_args(), "epoch": 42, "lang_model": lang,
                    "speaker_model": speakers, "pose_dim": 27, "gen_dict": state,
                    "dis_dict": disc}, path, **zip_format)
    return path, extra


# --------------------------------------------------------------------------- faithful import

@pytest.mark.parametrize("legacy", [False, True], ids=["zip", "legacy"])
@pytest.mark.parametrize("layout", ["s2ag", "gtc"])
def test_import_reference_layouts(tmp_path, vocab_classes, fixture_params, layout, legacy):
    gen, dis = fixture_params
    path, extra = save_reference_checkpoint(tmp_path, layout, legacy, gen, dis, vocab_classes)
    bundle = ci.import_checkpoint(path, **extra)

    cfg = preset("paper", n_words=N_WORDS, n_speakers=N_SPEAKERS)
    assert bundle.config == cfg
    aliases = tcn_aliases(cfg)
    assert set(bundle.generator) == set(gen) - set(aliases) == set(expected_shapes(cfg))
    for key, value in bundle.generator.items():
        assert bundle.generator[key].dtype == value.dtype == gen[key].dtype, key
        np.testing.assert_array_equal(value, gen[key], err_msg=key)
    assert set(bundle.discriminator) == set(dis)
    for key, value in bundle.discriminator.items():
        np.testing.assert_array_equal(value, dis[key], err_msg=key)
        assert value.dtype == dis[key].dtype
    assert bundle.vocab == EXPECTED_VOCAB
    assert bundle.speakers == EXPECTED_SPEAKERS
    if layout == "gtc":
        np.testing.assert_array_equal(bundle.mean_dir_vec, TED_MEAN_DIR_VEC + 0.5)
        assert bundle.provenance["epoch"] == 42
        assert "lmdb_train" in bundle.provenance["training_data"]
    else:
        np.testing.assert_array_equal(bundle.mean_dir_vec, TED_MEAN_DIR_VEC)
    np.testing.assert_array_equal(bundle.mean_pose, TED_MEAN_POSE)
    assert bundle.skeleton["joints_4_6"] == "left"
    assert len(bundle.provenance["source_sha256"]) == 64

    saved = save_bundle(bundle, tmp_path / "imported.safetensors")
    again = load_bundle(saved)
    assert again.config == cfg and again.vocab == EXPECTED_VOCAB
    np.testing.assert_array_equal(again.generator["gru.weight_hh_l3_reverse"],
                                  gen["gru.weight_hh_l3_reverse"])


def test_import_infers_compact_config(tmp_path, vocab_classes):
    cfg = preset("compact", n_words=N_WORDS, n_speakers=N_SPEAKERS)
    rng = np.random.default_rng(3)
    gen = {k: (np.array(4) if k.endswith("num_batches_tracked")
               else rng.standard_normal(s).astype(np.float32))
           for k, s in expected_shapes(cfg).items()}
    dis = {k: (np.array(4) if k.endswith("num_batches_tracked")
               else rng.standard_normal(s).astype(np.float32))
           for k, s in expected_shapes(cfg, "discriminator").items()}
    # Aliases appear only as real modules would have them: alongside the canonical keys.
    gen.update({alias: gen[canon] for alias, canon in tcn_aliases(cfg).items()})
    path = tmp_path / "compact.pth.tar"
    torch.save({"gen_model_dict": torch_state_dict(gen), "dis_model_dict": torch_state_dict(dis)},
               path)
    lang, speakers = make_vocabs(vocab_classes["utils.vocab"])
    (tmp_path / "vocab.pkl").write_bytes(pickle.dumps(lang, protocol=5))
    bundle = ci.import_checkpoint(path, vocab_path=tmp_path / "vocab.pkl")
    assert bundle.config == cfg
    assert bundle.speakers == [f"speaker {i}" for i in range(N_SPEAKERS)]  # none given
    assert bundle.provenance["speakers_source"] == "unnamed"


def test_s2ag_checkpoint_needs_the_vocabulary(tmp_path, vocab_classes, fixture_params):
    gen, dis = fixture_params
    path, _ = save_reference_checkpoint(tmp_path, "s2ag", False, gen, dis, vocab_classes)
    with pytest.raises(S2AGInputError, match="vocab_cache.pkl"):
        ci.import_checkpoint(path)


def test_dataparallel_prefix_and_gtc_spelling(tmp_path, vocab_classes, fixture_params):
    gen, dis = fixture_params
    renamed = {"module." + k.replace("speaker_log_var.", "speaker_logvar."): v
               for k, v in gen.items()}
    path = tmp_path / "dp.bin"
    torch.save({"gen_model_dict": torch_state_dict(renamed)}, path)
    lang, speakers = make_vocabs(vocab_classes["utils.vocab"])
    (tmp_path / "v.pkl").write_bytes(pickle.dumps(lang))
    bundle = ci.import_checkpoint(path, vocab_path=tmp_path / "v.pkl")
    np.testing.assert_array_equal(bundle.generator["speaker_log_var.weight"],
                                  gen["speaker_log_var.weight"])
    assert bundle.discriminator is None


def test_gtc_generator_is_refused_clearly(tmp_path, reference_dir, vocab_classes):
    layout = json.loads((reference_dir / "gtc_generator_state_dict.json").read_text())
    entries = layout["gtc_generator"]["state_dict"]
    gen = {e["key"]: np.zeros(e["shape"], np.int64 if e["dtype"] == "int64" else np.float32)
           for e in entries}
    lang, speakers = make_vocabs(vocab_classes["model.vocab"])
    path = tmp_path / "multimodal_context_checkpoint_best.bin"
    torch.save({"args": gtc_args(), "epoch": 1, "lang_model": lang, "speaker_model": speakers,
                "pose_dim": 27, "gen_dict": torch_state_dict(gen)}, path)
    with pytest.raises(S2AGInputError, match="GTC .trimodal. PoseGenerator"):
        ci.import_checkpoint(path)


def test_shape_mismatch_is_reported(tmp_path, vocab_classes, fixture_params):
    gen, dis = dict(fixture_params[0]), fixture_params[1]
    gen["out.0.bias"] = np.zeros(149, np.float32)
    path, extra = save_reference_checkpoint(tmp_path, "s2ag", False, gen, dis, vocab_classes)
    with pytest.raises(S2AGInputError, match=r"wrong shapes: out.0.bias is \(149,\)") as info:
        ci.import_checkpoint(path, **extra)
    assert str(path) in str(info.value)


def test_vocabulary_size_must_match(tmp_path, vocab_classes, fixture_params):
    gen, dis = fixture_params
    path, extra = save_reference_checkpoint(tmp_path, "s2ag", False, gen, dis, vocab_classes)
    lang, _ = make_vocabs(vocab_classes["utils.vocab"])
    lang.index_word("one too many")
    extra["vocab_path"].write_bytes(pickle.dumps(lang))
    with pytest.raises(S2AGInputError, match="n_words = 21 but the weights have 20"):
        ci.import_checkpoint(path, **extra)


# --------------------------------------------------------------------------- the reader itself

@pytest.mark.parametrize("legacy", [False, True], ids=["zip", "legacy"])
def test_reader_handles_views_dtypes_and_shared_storage(tmp_path, legacy):
    base = torch.arange(24, dtype=torch.float32).reshape(4, 6)
    tensors = {
        "transposed": base.t(), "slice": base[1:3, 2:5], "shared": base,
        "half": torch.linspace(-2, 2, 7).half(), "double": torch.randn(3, 2).double(),
        "bf16": torch.tensor([1.0, -2.5, 3.140625]).bfloat16(), "bool": torch.tensor([True, False]),
        "int32": torch.tensor([1, -2], dtype=torch.int32), "scalar": torch.tensor(7),
        "empty": torch.zeros(0, 3), "param": torch.nn.Parameter(torch.ones(2)),
    }
    path = tmp_path / "t.pt"
    torch.save({"tensors": tensors, "extra": [1, 2.5, "x", None, {"a": (1, 2)}, {3, 4}]},
               path, _use_new_zipfile_serialization=not legacy)
    loaded = ci.read_torch_file(path)
    for name, tensor in tensors.items():
        want = tensor.detach().float().numpy() if name == "bf16" else tensor.detach().numpy()
        got = loaded["tensors"][name]
        assert got.shape == want.shape and got.dtype == want.dtype, name
        np.testing.assert_array_equal(got, want, err_msg=name)
        assert got.flags.writeable
    assert loaded["extra"] == [1, 2.5, "x", None, {"a": (1, 2)}, {3, 4}]


def test_vocab_pickle_with_numpy_arrays(tmp_path, vocab_classes):
    lang, _ = make_vocabs(vocab_classes["utils.vocab"],
                          np.arange(N_WORDS * 3, dtype=np.float32).reshape(N_WORDS, 3))
    for protocol in (2, 4, 5):
        path = tmp_path / f"v{protocol}.pkl"
        path.write_bytes(pickle.dumps(lang, protocol=protocol))
        holder = ci.read_pickle_file(path)
        np.testing.assert_array_equal(holder.attrs["word_embedding_weights"],
                                      lang.word_embedding_weights)
        assert holder.attrs["index2word"] == lang.index2word


# --------------------------------------------------------------------------- damaged inputs

def test_not_a_checkpoint(tmp_path):
    cases = {
        "random.bin": os.urandom(256),
        "text.bin": b"hello, this is not a checkpoint\n",
        "plain.pkl": pickle.dumps({"gen_dict": [1, 2, 3]}),
    }
    for name, content in cases.items():
        path = tmp_path / name
        path.write_bytes(content)
        with pytest.raises(S2AGInputError, match="torch checkpoint") as info:
            ci.import_checkpoint(path)
        assert str(path) in str(info.value)
    with pytest.raises(S2AGInputError, match="no such file"):
        ci.import_checkpoint(tmp_path / "absent.bin")


def test_zip_without_torch_pickle(tmp_path):
    path = tmp_path / "other.zip"
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("readme.txt", "hi")
    with pytest.raises(S2AGInputError, match="not a torch checkpoint"):
        ci.import_checkpoint(path)


@pytest.mark.parametrize("legacy", [False, True], ids=["zip", "legacy"])
def test_truncated_checkpoint(tmp_path, legacy, vocab_classes, fixture_params):
    gen, dis = fixture_params
    path, extra = save_reference_checkpoint(tmp_path, "s2ag", legacy, gen, dis, vocab_classes)
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.raises(S2AGInputError, match="truncated"):
        ci.import_checkpoint(path, **extra)


def test_missing_generator(tmp_path):
    path = tmp_path / "opt.bin"
    torch.save({"optimizer": {"lr": 0.1}, "epoch": 3}, path)
    with pytest.raises(S2AGInputError, match="no generator weights found"):
        ci.import_checkpoint(path)


def test_zip_storage_of_wrong_size(tmp_path):
    path = tmp_path / "w.pt"
    torch.save({"gen_dict": {"a": torch.zeros(10)}}, path)
    src = zipfile.ZipFile(path)
    rewritten = tmp_path / "w2.pt"
    with zipfile.ZipFile(rewritten, "w") as out:
        for info in src.infolist():
            data = src.read(info)
            if "/data/" in info.filename:
                data = data[:8]
            out.writestr(info.filename, data)
    with pytest.raises(S2AGInputError, match="expected 40"):
        ci.import_checkpoint(rewritten)


def test_broadcast_tensor_bomb_is_refused(tmp_path):
    path = tmp_path / "bomb.pt"
    torch.save({"gen_dict": {"a": torch.zeros(1).expand(10 ** 6)}}, path)  # stride 0
    with pytest.raises(S2AGInputError, match="more elements than its storage"):
        ci.read_torch_file(path)


# --------------------------------------------------------------------------- malicious pickles

class _RunsCommand:
    def __init__(self, func, *args):
        self.func, self.args = func, args

    def __reduce__(self):
        return self.func, self.args


def _payloads(marker):
    cmd = f"touch {marker}"
    return {
        "os.system": _RunsCommand(os.system, cmd),
        "builtins.eval": _RunsCommand(eval, f"__import__('os').system({cmd!r})"),
        "builtins.exec": _RunsCommand(exec, f"import os; os.system({cmd!r})"),
    }


def _getattr_pickle(marker) -> bytes:
    """getattr(__import__('os'), 'system')('touch marker'), written by hand."""
    return (b"cbuiltins\ngetattr\n(cbuiltins\n__import__\n(Vos\ntRVsystem\ntR(V"
            + f"touch {marker}".encode() + b"\ntR.")


def _in_torch_zip(payload_bytes: bytes, path):
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("archive/data.pkl", payload_bytes)
        z.writestr("archive/version", "3\n")


def _expect_refusal(path, marker, name, reader=ci.import_checkpoint):
    with pytest.raises(S2AGInputError, match="refusing to load") as info:
        reader(path)
    message = str(info.value)
    assert str(path) in message and "a weights file never needs" in message
    assert name.split(".")[-1] in message
    assert not marker.exists()


@pytest.mark.parametrize("name", ["os.system", "builtins.eval", "builtins.exec"])
def test_malicious_pickles_are_refused(tmp_path, name):
    marker = tmp_path / "pwned"
    evil = _payloads(marker)[name]
    raw = pickle.dumps(evil, protocol=2)

    plain = tmp_path / "plain.pkl"
    plain.write_bytes(raw)
    _expect_refusal(plain, marker, name)
    _expect_refusal(plain, marker, name, reader=ci.read_pickle_file)

    handmade = tmp_path / "handmade.pt"
    _in_torch_zip(raw, handmade)
    _expect_refusal(handmade, marker, name)

    for legacy in (False, True):  # torch.save's own writer, payload nested in a checkpoint
        saved = tmp_path / f"saved_{legacy}.pt"
        torch.save({"gen_dict": {"a": torch.zeros(2)}, "args": evil}, saved,
                   _use_new_zipfile_serialization=not legacy)
        _expect_refusal(saved, marker, name)
    assert not marker.exists()


def test_getattr_chain_is_refused(tmp_path):
    marker = tmp_path / "pwned"
    raw = _getattr_pickle(marker)
    for path in (tmp_path / "g.pkl", tmp_path / "g.pt"):
        if path.suffix == ".pt":
            _in_torch_zip(raw, path)
        else:
            path.write_bytes(raw)
        _expect_refusal(path, marker, "builtins.getattr")


def test_state_cannot_reach_whitelisted_functions(tmp_path):
    """BUILD on a whitelisted callable (to rewrite e.g. its __defaults__) is refused."""
    raw = (b"\x80\x02ctorch._utils\n_rebuild_tensor_v2\nN}X\x0c\x00\x00\x00__defaults__"
           b"K\x01\x85s\x86b.")
    path = tmp_path / "b.pkl"
    path.write_bytes(raw)
    with pytest.raises(S2AGInputError, match="set state"):
        ci.read_pickle_file(path)
    assert ci._rebuild_tensor.__defaults__ is None


def test_holder_state_cannot_set_dunders(tmp_path):
    raw = (b"\x80\x02cargparse\nNamespace\n)\x81}X\x0c\x00\x00\x00__setstate__"
           b"cbuiltins\nset\nsb.")
    path = tmp_path / "h.pkl"
    path.write_bytes(raw)
    with pytest.raises(S2AGInputError, match="malformed state"):
        ci.read_pickle_file(path)


def test_object_arrays_are_refused(tmp_path):
    path = tmp_path / "o.pkl"
    path.write_bytes(pickle.dumps(np.array([1, "x"], dtype=object)))
    with pytest.raises(S2AGInputError, match="dtype 'O8'|Python objects"):
        ci.read_pickle_file(path)


def test_whitelist_is_small_and_explicit():
    allowed = allowed_globals()
    for needed in ("collections.OrderedDict", "torch._utils._rebuild_tensor_v2",
                   "torch.FloatStorage", "argparse.Namespace", "utils.vocab.Vocab",
                   "model.vocab.Vocab", "numpy.core.multiarray._reconstruct"):
        assert needed in allowed
    for forbidden in ("builtins.eval", "builtins.exec", "builtins.getattr", "os.system",
                      "posix.system", "subprocess.Popen", "builtins.__import__"):
        assert forbidden not in allowed


# --------------------------------------------------------------------------- load_any

def test_load_any_dispatches(tmp_path, vocab_classes, fixture_params):
    gen, dis = fixture_params
    path, extra = save_reference_checkpoint(tmp_path, "gtc", False, gen, dis, vocab_classes)
    imported = ci.load_any(path)
    ours = save_bundle(imported, tmp_path / "model.safetensors")
    assert ci.load_any(ours).config == imported.config
    renamed = tmp_path / "model.weights"  # our format is recognised by content, too
    renamed.write_bytes(ours.read_bytes())
    assert ci.load_any(renamed).vocab == imported.vocab


def test_bare_state_dict_is_read_as_generator(tmp_path):
    """A bare state dict saved with torch.save imports as a generator."""
    gen = {k: torch.zeros(1) for k in ("a", "b")}
    path = tmp_path / "bare.pt"
    torch.save(gen, path)
    with pytest.raises(S2AGInputError, match="no recognisable audio encoder"):
        ci.import_checkpoint(path)
    assert isinstance(ci.read_torch_file(path)["a"], np.ndarray)
