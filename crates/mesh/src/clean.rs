//! TODO(helper): clean
