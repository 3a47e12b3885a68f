//! TODO(helper): geodesic
