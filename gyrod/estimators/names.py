"""The names of the filtering methods, apart from their implementations (which import numba
and pywavelets only when a method is built)."""

#: the paper's methods (Chen et al. 2009): AR + simple KF, multiscale + AR + simple KF,
#: multiscale + AR + fuzzy-adaptive KF
PAPER_METHODS = ("ar-skf", "ms-skf", "ms-fakf")
#: gyrod's default: the rate-preserving multiscale filter (docs/rate-preserving-filter.md)
DEFAULT_METHOD = "ms-rate"
