"""A SIGKILL in the middle of saving parameters never leaves a half-written parameter file."""
import itertools
import multiprocessing
import os
import random
import signal
import time

from fc_firmware.firmware import make_registry
from fc_firmware.shell.param_store import ParamStore

def _writer(path, ready) -> None:
    """Save the whole parameter table over and over (every float parameter changed each time)."""
    reg = make_registry()
    store = ParamStore(path, 0)
    store.load()
    names = [n for n in reg.names() if reg.definition(n).kind == "float"]
    ready.set()
    for k in itertools.count():
        for n in names:  # every parameter changed, so each save writes the whole table
            d = reg.definition(n)
            store.values[n] = d.min + (d.max - d.min) * ((k * 7919 + hash(n)) % 1000) / 1000.0
        store.save()


def test_sigkill_while_saving_never_leaves_a_torn_file(tmp_path):
    # the writers are forked from this process: no interpreter start and imports per kill
    ctx = multiprocessing.get_context("fork")
    rng = random.Random(7)
    loads = 0
    for i in range(25):
        ready = ctx.Event()
        p = ctx.Process(target=_writer, args=(tmp_path, ready), daemon=True)
        p.start()
        try:
            assert ready.wait(30.0), "the writer never started"
            time.sleep(rng.uniform(0.0, 0.15))  # kill at a random point of a save
        finally:
            os.kill(p.pid, signal.SIGKILL)
            p.join()
        store = ParamStore(tmp_path, 0)
        values, problem = store.load()
        assert problem is None, f"kill {i}: {problem}"
        loads += bool(values)
        assert not list(tmp_path.glob("*.corrupt-*"))
        assert not list(tmp_path.glob("*.tmp"))  # what a killed save left is cleaned at load
    assert loads >= 20  # the file existed (and was whole) after nearly every kill
