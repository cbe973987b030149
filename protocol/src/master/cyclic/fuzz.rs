//! fuzz body (below)
