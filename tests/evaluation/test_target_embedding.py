"""GloVe target embeddings: bundled 50d vectors, user text files, multi-word averaging, errors."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mvfm.envs.procroom.catalog import CLASS_NAMES, TARGET_CLASSES
from mvfm.rl.target_embedding import (
    TargetEmbedding,
    UnknownWordError,
    bundled_glove_dir,
    class_words,
    target_embedding_table,
)


def raw_vectors(words):
    """The bundled vectors read straight from the package files (independent of the module)."""
    import pyarrow.parquet as pq

    folder = bundled_glove_dir()
    matrix = np.load(next(folder.glob("*.npy")), mmap_mode="r")
    vocab = pq.read_table(next(folder.glob("*.parquet"))).column(0).to_pylist()
    return {w: np.array(matrix[vocab.index(w)]) for w in words}


def test_bundled_table_covers_every_procroom_class():
    table = target_embedding_table(CLASS_NAMES)
    assert table.shape == (len(CLASS_NAMES), 50) and table.dtype == torch.float32
    assert torch.isfinite(table).all()
    # Distinct classes get distinct vectors.
    assert torch.cdist(table, table).add(torch.eye(len(CLASS_NAMES))).min() > 0


def test_single_and_multi_word_names_match_the_raw_vectors():
    raw = raw_vectors(["fridge", "coffee", "maker", "alarm", "clock", "trash", "can", "toilet", "paper"])
    names = ["fridge", "coffee maker", "alarm clock", "trash can", "toilet paper"]
    table = target_embedding_table(names).numpy()
    np.testing.assert_allclose(table[0], raw["fridge"], rtol=0, atol=0)
    np.testing.assert_allclose(table[1], (raw["coffee"] + raw["maker"]) / 2, rtol=1e-6)
    np.testing.assert_allclose(table[2], (raw["alarm"] + raw["clock"]) / 2, rtol=1e-6)
    np.testing.assert_allclose(table[3], (raw["trash"] + raw["can"]) / 2, rtol=1e-6)
    np.testing.assert_allclose(table[4], (raw["toilet"] + raw["paper"]) / 2, rtol=1e-6)
    # Known values: the first line of Stanford's glove.6B.50d.txt is "the 0.418 0.24968 -0.41242 ...".
    assert target_embedding_table(["The"])[0, :3].tolist() == pytest.approx([0.418, 0.24968, -0.41242])


def test_names_are_case_insensitive_and_split_on_separators():
    assert class_words("Coffee Maker") == ["coffee", "maker"]
    assert class_words("soap_bottle") == ["soap", "bottle"]
    a = target_embedding_table(["Coffee Maker", "TV"])
    b = target_embedding_table(["coffee maker", "tv"])
    c = target_embedding_table(["coffee_maker", "tv"])
    assert torch.equal(a, b) and torch.equal(b, c)


def write_glove(path, rows):
    path.write_text("".join(f"{w} {' '.join(f'{v:.4f}' for v in vec)}\n" for w, vec in rows))
    return path


def test_user_text_file_300d(tmp_path):
    rng = np.random.default_rng(0)
    vocab = {w: rng.standard_normal(300).round(4) for w in ["the", "soap", "bottle", "sink", "towel"]}
    path = write_glove(tmp_path / "glove.6B.300d.txt", vocab.items())
    table = target_embedding_table(["sink", "soap bottle"], glove_path=path)
    assert table.shape == (2, 300)
    np.testing.assert_allclose(table[0].numpy(), vocab["sink"], atol=1e-6)
    np.testing.assert_allclose(table[1].numpy(), (vocab["soap"] + vocab["bottle"]) / 2, atol=1e-5)


def test_missing_word_raises_naming_it_unless_random_fallback(tmp_path):
    path = write_glove(tmp_path / "small.txt", [("sink", [1.0, 0.0]), ("towel", [0.0, 1.0])])
    with pytest.raises(UnknownWordError, match="'soap' of class 'soap bottle'"):
        target_embedding_table(["sink", "soap bottle"], glove_path=path)
    with pytest.raises(KeyError, match="zqxwv"):
        target_embedding_table(["zqxwv widget"])
    with pytest.warns(UserWarning, match="soap"):
        a = target_embedding_table(["sink", "soap bottle"], glove_path=path, unknown_words="random")
    b = target_embedding_table(["sink", "soap bottle"], glove_path=path, unknown_words="random")
    assert torch.equal(a, b)  # deterministic
    assert torch.equal(a[0], torch.tensor([1.0, 0.0]))
    with pytest.raises(ValueError, match="'error' or 'random'"):
        target_embedding_table(["sink"], unknown_words="zero")


def test_missing_file_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="glove.6B.300d.txt"):
        target_embedding_table(["sink"], glove_path=tmp_path / "glove.6B.300d.txt")


def test_module_is_a_frozen_buffer_lookup():
    emb = TargetEmbedding(TARGET_CLASSES)
    assert emb.embedding_dim == 50 and list(emb.parameters()) == []
    assert "table" in emb.state_dict()
    ids = torch.tensor([[0, 3], [5, 1]])
    out = emb(ids)
    assert out.shape == (2, 2, 50)
    assert torch.equal(out[1, 0], target_embedding_table(TARGET_CLASSES)[5])
    with pytest.raises(TypeError, match="integer"):
        emb(torch.zeros(2))


def test_the_parsed_table_is_cached(tmp_path, monkeypatch):
    from mvfm.rl import target_embedding as te

    path = write_glove(tmp_path / "g.txt", [("sink", [1.0, 2.0])])
    reads = []
    real = te._read_text
    monkeypatch.setattr(te, "_read_text", lambda p, w: reads.append(p) or real(p, w))
    a = target_embedding_table(["sink"], glove_path=path)
    assert torch.equal(target_embedding_table(["sink"], glove_path=path), a) and len(reads) == 1
    write_glove(path, [("sink", [3.0, 4.0])])  # an edited file is read again (mtime is in the key)
    import os

    st = os.stat(path)
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    b = target_embedding_table(["sink"], glove_path=path)
    assert a.tolist() == [[1.0, 2.0]] and b.tolist() == [[3.0, 4.0]] and len(reads) == 2
