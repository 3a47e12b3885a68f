//! TODO(helper): knn
