"""Word-level tokenizer for task instructions and the language-token embedding.

Tokenisation: lower-case, split into runs of letters/digits (``[a-z0-9]+``, so punctuation is
dropped and ``"pick_up"`` gives ``pick``, ``up``).  Ids: ``0 = <pad>``, ``1 = <unk>``, then the
vocabulary words in sorted order (deterministic for a given instruction set).  Unknown words
map to ``<unk>``; encodings longer than ``max_len`` are truncated.
"""

from __future__ import annotations

import json
import re
from typing import Sequence, Union

import jax
import numpy as np
from flax import nnx

from .config import PolicyConfig

Array = jax.Array

PAD, UNK = "<pad>", "<unk>"
PAD_ID, UNK_ID = 0, 1
_WORD = re.compile(r"[a-z0-9]+")


def split_words(text: str) -> list[str]:
    """``"Put the bowl on the plate."`` -> ``['put', 'the', 'bowl', 'on', 'the', 'plate']``."""
    if not isinstance(text, str):
        raise ValueError(f"expected a str instruction, got {type(text).__name__}")
    return _WORD.findall(text.lower())


class WordTokenizer:
    """Word-level tokenizer.  Build with :meth:`from_instructions`; save with :meth:`to_json`."""

    def __init__(self, words: Sequence[str]):
        words = list(words)
        if len(set(words)) != len(words):
            raise ValueError("WordTokenizer vocabulary has duplicate words")
        for w in words:
            if not isinstance(w, str) or not _WORD.fullmatch(w):
                raise ValueError(f"invalid vocabulary word {w!r}: expected a lower-case run of [a-z0-9]")
        self.words = words
        self.index = {w: i + 2 for i, w in enumerate(words)}

    @classmethod
    def from_instructions(cls, instructions: Sequence[str]) -> "WordTokenizer":
        """Vocabulary = sorted set of words of ``instructions`` (a list of str)."""
        if isinstance(instructions, str):
            raise ValueError("from_instructions expects a list of instructions, got a single str")
        vocab = set()
        for s in instructions:
            vocab.update(split_words(s))
        return cls(sorted(vocab))

    @property
    def vocab_size(self) -> int:
        """Number of ids including ``<pad>`` and ``<unk>`` (must be <= ``PolicyConfig.vocab_size``)."""
        return len(self.words) + 2

    def id_to_token(self, i: int) -> str:
        if i == PAD_ID:
            return PAD
        if i == UNK_ID:
            return UNK
        return self.words[i - 2]

    def encode(self, text: Union[str, Sequence[str]], max_len: int) -> tuple[np.ndarray, np.ndarray]:
        """str -> ``(ids (max_len,) int32, mask (max_len,) bool)``; list of n str -> ``(n, max_len)``.

        Padding positions have id 0 and mask False.
        """
        if not isinstance(max_len, (int, np.integer)) or max_len <= 0:
            raise ValueError(f"max_len must be a positive int, got {max_len!r}")
        single = isinstance(text, str)
        texts = [text] if single else list(text)
        ids = np.zeros((len(texts), max_len), np.int32)
        mask = np.zeros((len(texts), max_len), bool)
        for r, s in enumerate(texts):
            toks = [self.index.get(w, UNK_ID) for w in split_words(s)][:max_len]
            ids[r, : len(toks)] = toks
            mask[r, : len(toks)] = True
        return (ids[0], mask[0]) if single else (ids, mask)

    def decode(self, ids) -> str:
        """Inverse of :meth:`encode` up to case/punctuation; pads are dropped."""
        return " ".join(self.id_to_token(int(i)) for i in np.asarray(ids).reshape(-1) if int(i) != PAD_ID)

    def to_json(self) -> str:
        return json.dumps({"type": "WordTokenizer", "words": self.words})

    @classmethod
    def from_json(cls, s: str) -> "WordTokenizer":
        d = json.loads(s)
        if not isinstance(d, dict) or d.get("type") != "WordTokenizer" or not isinstance(d.get("words"), list):
            raise ValueError("not a WordTokenizer JSON document (expected {'type': 'WordTokenizer', 'words': [...]})")
        return cls(d["words"])

    def __eq__(self, other) -> bool:
        return isinstance(other, WordTokenizer) and self.words == other.words

    def __repr__(self) -> str:
        return f"WordTokenizer(vocab_size={self.vocab_size})"


class TextEmbed(nnx.Module):
    """Language tokens ``(B, L) int32 -> (B, L, width)``: word embedding + learned position
    embedding (``L <= max_text_len``).  Part of the backbone."""

    def __init__(self, cfg: PolicyConfig, *, rngs: nnx.Rngs):
        dt, pdt = cfg.compute_dtype, cfg.weight_dtype
        self.dtype = dt
        self.embed = nnx.Embed(cfg.vocab_size, cfg.width, dtype=dt, param_dtype=pdt,
                               embedding_init=nnx.initializers.normal(0.02), rngs=rngs)
        self.pos = nnx.Param(0.02 * jax.random.normal(rngs.params(), (cfg.max_text_len, cfg.width), pdt))

    def __call__(self, tokens: Array) -> Array:
        length = tokens.shape[1]
        return self.embed(tokens).astype(self.dtype) + self.pos[...][:length].astype(self.dtype)
