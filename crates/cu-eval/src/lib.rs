//! KITTI evaluation.
