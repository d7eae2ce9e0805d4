"""The flight-controller process: the firmware core behind its MAVLink links (``loop``), its
parameter files and store (``param_store``) and its command line (``main``)."""
