//! Characterization files (TOML) → module records. Schema: `data/modules/schunk-lwa4p.toml`.
