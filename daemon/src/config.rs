//! The daemon's configuration file (`/etc/clampd/clampd.toml`): serde structs with documented
//! defaults and start-up validation whose errors name the key and the bad value.
