//! Parametric human template from the MPFB2 assets of the `anny` wheel. TODO(helper)
