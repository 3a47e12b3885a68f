//! TODO(helper): ops
