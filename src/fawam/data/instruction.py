"""Instruction text -> token ids for the video DiT's bag-of-words conditioning (SPEC 5).

GE conditions on a frozen text encoder; none can be downloaded here, and our instructions are
one short sentence per task, so a hashed bag of words is enough: lower-case words, each hashed
with CRC32 (stable across processes and Python versions, unlike `hash`) into [1, vocab_size),
0 is padding. The video DiT averages the embeddings of the non-padding ids.
"""

from __future__ import annotations

import re
import zlib

import numpy as np

_WORD = re.compile(r"[a-z0-9]+")


def tokenize_instruction(text: str, vocab_size: int, max_len: int = 16) -> np.ndarray:
    """-> int64 [max_len]: ids of the first `max_len` words, zero-padded."""
    if not isinstance(text, str) or not text.strip():
        raise ValueError(f"instruction must be a non-empty string, got {text!r}")
    if vocab_size < 2:
        raise ValueError(f"vocab_size must be >= 2, got {vocab_size}")
    ids = [1 + zlib.crc32(w.encode()) % (vocab_size - 1) for w in _WORD.findall(text.lower())][:max_len]
    out = np.zeros(max_len, dtype=np.int64)
    out[:len(ids)] = ids
    return out
