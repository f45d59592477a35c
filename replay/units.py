"""Unit conversions every log reader shares."""

#: standard gravity, m/s^2 per g: every reader's accelerometer unit conversion (CSV ``ax_g`` /
#: ``ax_mg``, MAVLink's mG)
G0_M_S2 = 9.80665
