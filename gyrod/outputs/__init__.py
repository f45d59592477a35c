"""Outputs of the daemon (run on the vehicle): MAVLink out (``mavout``), the file sinks
(``files``: ``--out csv:``, ``--record``) and the rerun diagnostics (``rerun_sink`` with its
``rerun_layout`` and ``rerun_analysis`` pieces).

Importing this package imports none of them: the daemon loads ``mavout`` and the rerun
modules only when their option is on (rerun and pymavlink are heavy).
"""
