"""Noise analysis shared by the desk and the vehicle: ``allan`` (overlapping Allan deviation,
IEEE Std 952 five-term fit) is used by the lab (``gyrod analyze``, ``gyrod compare``) and, at
run time, by the rerun sink's live ADEV worker (only when ``--rerun`` is on).
"""
