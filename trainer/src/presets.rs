//! Per-map presets (`trainer/presets/maps/`), compiled into the binary: `trainer run --map M`
//! applies the one for M unless `--config` is given, and the resolved config names it
//! (`preset`). Each file cites the source of every value it sets.

use crate::config::{Config, ConfigError};

/// A shipped map preset.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Preset {
    /// Path inside the repository (what the resolved config records).
    pub name: &'static str,
    /// The TOML text.
    pub text: &'static str,
}

macro_rules! preset {
    ($file:literal) => {
        Preset {
            name: concat!("trainer/presets/maps/", $file),
            text: include_str!(concat!("../presets/maps/", $file)),
        }
    };
}

/// Every map preset, with the maps it applies to.
pub const MAP_PRESETS: [(&[&str], Preset); 8] = [
    (&["3m"], preset!("3m.toml")),
    (&["3s_vs_5z"], preset!("3s_vs_5z.toml")),
    (&["5m_vs_6m"], preset!("5m_vs_6m.toml")),
    (&["3s5z_vs_3s6z"], preset!("3s5z_vs_3s6z.toml")),
    (&["6h_vs_8z"], preset!("6h_vs_8z.toml")),
    (&["MMM2"], preset!("MMM2.toml")),
    (&["corridor"], preset!("corridor.toml")),
    (
        &[
            "academy_3_vs_1_with_keeper",
            "academy_counterattack_easy",
            "academy_counterattack_hard",
        ],
        preset!("football.toml"),
    ),
];

/// The preset for `map`, if one ships.
pub fn for_map(map: &str) -> Option<Preset> {
    MAP_PRESETS
        .iter()
        .find(|(maps, _)| maps.contains(&map))
        .map(|(_, p)| *p)
}

/// Applies every key of `preset` to `cfg` as an override (nested tables as dotted keys) and
/// records its name in `cfg.preset`.
pub fn apply(cfg: &mut Config, preset: &Preset) -> Result<(), ConfigError> {
    let table: toml::Table = toml::from_str(preset.text).map_err(|e| ConfigError::Parse {
        origin: preset.name.into(),
        message: e.to_string(),
    })?;
    apply_table(cfg, &table)?;
    cfg.preset = Some(preset.name.to_string());
    Ok(())
}

/// Applies every key of `table` to `cfg` with [`Config::set`] (nested tables as dotted keys,
/// e.g. `[env_args] state = "smax"` as `env_args.state`).
pub fn apply_table(cfg: &mut Config, table: &toml::Table) -> Result<(), ConfigError> {
    fn walk(cfg: &mut Config, prefix: &str, table: &toml::Table) -> Result<(), ConfigError> {
        for (key, value) in table {
            let key = if prefix.is_empty() {
                key.clone()
            } else {
                format!("{prefix}.{key}")
            };
            match value {
                toml::Value::Table(t) => walk(cfg, &key, t)?,
                v => cfg.set(&format!("{key}={v}"))?,
            }
        }
        Ok(())
    }
    walk(cfg, "", table)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_preset_applies_and_names_itself() {
        for (maps, preset) in MAP_PRESETS {
            for map in maps {
                assert!(envs::make(map).is_ok(), "{map} is not a map");
                assert_eq!(for_map(map), Some(preset));
            }
            let mut cfg = Config::default();
            apply(&mut cfg, &preset).unwrap();
            cfg.validate().unwrap();
            assert_eq!(cfg.preset.as_deref(), Some(preset.name));
            assert!(
                std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
                    .join("..")
                    .join(preset.name)
                    .is_file(),
                "{} is not where its name says",
                preset.name
            );
        }
        let mut cfg = Config::default();
        apply(&mut cfg, &for_map("6h_vs_8z").unwrap()).unwrap();
        assert_eq!((cfg.td_lambda, cfg.epsilon_anneal_time), (0.3, 500_000));
        let mut cfg = Config::default();
        apply(&mut cfg, &for_map("5m_vs_6m").unwrap()).unwrap();
        assert_eq!(cfg.td_lambda, 0.3, "the session-26 recipe screen's pick");
        let mut cfg = Config::default();
        apply(&mut cfg, &for_map("3s5z_vs_3s6z").unwrap()).unwrap();
        assert_eq!(cfg.rnn_hidden_dim, 256);
        let mut cfg = Config::quickstart();
        let default_map = for_map(&cfg.map).unwrap();
        apply(&mut cfg, &default_map).unwrap();
        assert_eq!(
            cfg.batch_size, 128,
            "the default run trains with pymarl2's batch"
        );
        assert_eq!(for_map("2s3z"), None);
    }
}
