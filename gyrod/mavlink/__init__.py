"""MAVLink plumbing shared by the input driver, the tlog reader and the MAVLink output.

``dialect`` is the one place gyrod imports pymavlink (MAVLink 2 guaranteed), ``signing``
the key file, outgoing signing and the input's signature guard.  Importing this package
imports neither (so no pymavlink until a MAVLink endpoint is used).
"""
