//! Cameras, view rigs and a CPU rasterizer. TODO(helper)
