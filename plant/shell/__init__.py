"""The plant process: the plant core behind the simulator link (``loop``, with its datagrams in
``frames`` and its socket and test-only link faults in ``link``) and its command line (``main``)."""
