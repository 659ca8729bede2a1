"""WordTokenizer: vocabulary, encode / decode, unknown words, padding, JSON round trip."""

from __future__ import annotations

import numpy as np
import pytest

from eventvla_jax.model import PAD_ID, UNK_ID, WordTokenizer, split_words

INSTR = ["Put the black bowl on the plate.", "open the top drawer of the cabinet", "pick up the ketchup and place it"]


def test_vocabulary_is_sorted_words_after_specials():
    tok = WordTokenizer.from_instructions(INSTR)
    words = sorted({w for s in INSTR for w in split_words(s)})
    assert tok.words == words and tok.vocab_size == len(words) + 2
    assert tok.id_to_token(PAD_ID) == "<pad>" and tok.id_to_token(UNK_ID) == "<unk>"
    assert split_words("Pick_up the BOWL, now!") == ["pick", "up", "the", "bowl", "now"]


def test_encode_single_and_batch():
    tok = WordTokenizer.from_instructions(INSTR)
    ids, mask = tok.encode("put the bowl on the plate", 10)
    assert ids.shape == (10,) and ids.dtype == np.int32 and mask.dtype == bool
    assert mask.tolist() == [True] * 6 + [False] * 4 and np.all(ids[6:] == PAD_ID)
    assert [tok.words[i - 2] for i in ids[:6]] == ["put", "the", "bowl", "on", "the", "plate"]
    ids2, mask2 = tok.encode(INSTR, 4)  # truncated to 4
    assert ids2.shape == (3, 4) and mask2.all()
    np.testing.assert_array_equal(ids2[0], tok.encode(INSTR[0], 4)[0])


def test_unknown_words_map_to_unk():
    tok = WordTokenizer.from_instructions(INSTR)
    ids, mask = tok.encode("put the spaceship on the plate", 8)
    assert ids[2] == UNK_ID and mask[:6].all()
    assert tok.decode(ids) == "put the <unk> on the plate"


def test_round_trip_and_json():
    tok = WordTokenizer.from_instructions(INSTR)
    for s in INSTR:
        ids, _ = tok.encode(s, 16)
        assert tok.decode(ids) == " ".join(split_words(s))
    tok2 = WordTokenizer.from_json(tok.to_json())
    assert tok2 == tok
    np.testing.assert_array_equal(tok2.encode(INSTR, 16)[0], tok.encode(INSTR, 16)[0])


def test_bad_inputs():
    tok = WordTokenizer.from_instructions(INSTR)
    with pytest.raises(ValueError, match="max_len"):
        tok.encode("put", 0)
    with pytest.raises(ValueError, match="WordTokenizer"):
        WordTokenizer.from_json('{"words": ["a"]}')
    with pytest.raises(ValueError, match="duplicate"):
        WordTokenizer(["a", "a"])
    with pytest.raises(ValueError, match="invalid vocabulary word"):
        WordTokenizer(["Hello"])
    with pytest.raises(ValueError, match="list of instructions"):
        WordTokenizer.from_instructions("put the bowl")
    with pytest.raises(ValueError, match="str"):
        tok.encode([3], 4)
