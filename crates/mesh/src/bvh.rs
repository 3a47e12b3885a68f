//! TODO(helper): bvh
