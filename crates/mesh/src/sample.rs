//! TODO(helper): sample
