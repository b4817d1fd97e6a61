"""The unrolled CPU lowering of JAX's Threefry hash (btlt_ppl._threefry): Random123's known answers, and JAX's own bits.

``import btlt_ppl`` registers it; ``BTLT_THREEFRY=rolled`` keeps JAX's rolled
loop. The reference for the hash is Random123's published known-answer
vectors; the reference for every draw the package makes is JAX's own rolled
lowering, run in a fresh process.
"""

import os
import subprocess
import sys

import jax
import numpy as np
import pytest
from jax.extend.random import threefry_2x32

from btlt_ppl import _threefry

#: Threefry-2x32 with 20 rounds: (key, counter, output) from Random123's
#: kat_vectors (Salmon et al. 2011), the vectors JAX's own tests use.
KAT = [
    ((0x00000000, 0x00000000), (0x00000000, 0x00000000), (0x6B200159, 0x99BA4EFE)),
    ((0xFFFFFFFF, 0xFFFFFFFF), (0xFFFFFFFF, 0xFFFFFFFF), (0x1CB996FC, 0xBB002BE7)),
    ((0x13198A2E, 0x03707344), (0x243F6A88, 0x85A308D3), (0xC4923A9C, 0x483DF7A0)),
]

#: Computes, in a fresh process, draws of every kind the package makes (the
#: world's, the agents', the library's and the suites'), alone and vmapped
#: over keys, and saves them to argv[1]. The lowering is a pure function of
#: the hash's inputs, so equal draws mean equal programs.
DRAWS = r"""
import sys
import jax
import numpy as np
jax.config.update("jax_enable_x64", True)
import btlt_ppl

key = jax.random.key(7)
keys = jax.random.split(key, 6)
out = {
    "split": jax.random.key_data(jax.random.split(key, 5)),
    "fold_in": jax.random.key_data(jax.random.fold_in(key, 3)),
    "bits": jax.random.bits(key, (33,)),
    "randint": jax.random.randint(key, (40,), 0, 398),
    "uniform32": jax.random.uniform(key, (40,), np.float32),
    "normal64": jax.random.normal(key, (40,), np.float64),
    "categorical": jax.random.categorical(key, np.zeros(4), shape=(40,)),
    "choice": jax.random.choice(key, 100, (14,), replace=False),
    "vmap_split": jax.random.key_data(jax.vmap(jax.random.split)(keys)),
    "vmap_randint": jax.vmap(lambda k, n: jax.random.randint(k, (), 0, n))(keys, np.arange(3, 9)),
    "vmap_normal": jax.jit(jax.vmap(lambda k: 0.5 + 2.0 * jax.random.normal(k, (3,))))(keys),
    "while_in_split": np.array("while" in jax.jit(lambda k: jax.random.split(k)).lower(key).compile().as_text()),
}
np.savez(sys.argv[1], **{k: np.asarray(v) for k, v in out.items()})
"""


def test_the_unrolled_lowering_is_in_place_and_has_no_loop():
    assert _threefry.install()  # import btlt_ppl installed it; a second call keeps it
    text = jax.jit(lambda k: jax.random.split(k, 3)).lower(jax.random.key(0)).compile().as_text()
    assert "while" not in text


@pytest.mark.parametrize(("key", "count", "expected"), KAT)
def test_hash_gives_random123s_known_answers(key, count, expected):
    key, count = np.array(key, np.uint32), np.array(count, np.uint32)
    assert [int(x) for x in jax.jit(threefry_2x32)(key, count)] == list(expected)
    # The function itself, on NumPy arrays.
    x0, x1 = _threefry.threefry2x32_unrolled(key[:1], key[1:], count[:1], count[1:])
    assert (int(x0[0]), int(x1[0])) == expected


def test_every_kind_of_draw_keeps_jaxs_rolled_bits(tmp_path):
    saved = {}
    for choice in _threefry.CHOICES:
        path = tmp_path / f"{choice}.npz"
        env = {**os.environ, "BTLT_THREEFRY": choice}
        result = subprocess.run([sys.executable, "-c", DRAWS, str(path)], env=env, capture_output=True, text=True)
        assert result.returncode == 0, result.stderr
        saved[choice] = dict(np.load(path))
    unrolled, rolled = saved["unrolled"], saved["rolled"]
    # The two processes did lower differently: JAX's rolled loop, and none.
    assert rolled.pop("while_in_split") and not unrolled.pop("while_in_split")
    assert unrolled.keys() == rolled.keys()
    for name in rolled:
        np.testing.assert_array_equal(unrolled[name], rolled[name], err_msg=name)


def test_an_unknown_choice_is_refused_by_name(monkeypatch):
    monkeypatch.setenv("BTLT_THREEFRY", "fast")
    with pytest.raises(ValueError, match="BTLT_THREEFRY must be one of"):
        _threefry.install()
