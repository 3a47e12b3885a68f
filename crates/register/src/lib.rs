//! Neural-Jacobian-Field registration (paper Sec. 3.3). TODO(helper)
