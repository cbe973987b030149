//! The on-the-fly model: synthesis from module records, `Model` + `Workspace`, algorithms, URDF.
