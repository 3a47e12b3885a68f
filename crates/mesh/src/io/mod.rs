//! TODO(helper): io
