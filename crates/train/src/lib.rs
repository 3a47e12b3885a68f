//! Training loop of the 2D correspondence adapter (CLIP-style contrastive loss +
//! geometry-grounded negative loss) on pairs rendered on the fly from the template.
//! Lands with the 2D model issue.
