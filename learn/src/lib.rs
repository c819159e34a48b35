//! wgrl-learn: burn learners. The learners issue (#3) fills this crate; it holds no code yet.
