"""A SIGKILL in the middle of saving parameters never leaves a half-written parameter file."""
import os
import random
import signal
import subprocess
import sys
import textwrap
import time

from fc_firmware.shell.param_store import ParamStore

WRITER = textwrap.dedent("""
    import sys, itertools
    sys.path.insert(0, sys.argv[2])
    from fc_firmware.shell.param_store import ParamStore
    from fc_firmware.firmware import make_registry
    reg = make_registry()
    store = ParamStore(sys.argv[1], 0)
    store.load()
    names = [n for n in reg.names() if reg.definition(n).kind == "float"]
    print("ready", flush=True)
    for k in itertools.count():
        for n in names:  # every parameter changed, so each save writes the whole table
            d = reg.definition(n)
            store.values[n] = d.min + (d.max - d.min) * ((k * 7919 + hash(n)) % 1000) / 1000.0
        store.save()
""")


def test_sigkill_while_saving_never_leaves_a_torn_file(tmp_path):
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    rng = random.Random(7)
    loads = 0
    for i in range(25):
        p = subprocess.Popen([sys.executable, "-c", WRITER, str(tmp_path), root], stdout=subprocess.PIPE, text=True)
        try:
            assert p.stdout.readline().strip() == "ready"
            time.sleep(rng.uniform(0.0, 0.15))  # kill at a random point of a save
        finally:
            p.send_signal(signal.SIGKILL)
            p.wait()
        store = ParamStore(tmp_path, 0)
        values, problem = store.load()
        assert problem is None, f"kill {i}: {problem}"
        loads += bool(values)
        assert not list(tmp_path.glob("*.corrupt-*"))
        assert not list(tmp_path.glob("*.tmp"))  # what a killed save left is cleaned at load
    assert loads >= 20  # the file existed (and was whole) after nearly every kill
