//! Prints iceoryx2's built-in default config as TOML: the starting point of configs/iceoryx2.toml.
fn main() {
    let config = iceoryx2::config::Config::default();
    print!(
        "{}",
        toml::to_string_pretty(&config).expect("the default config serialises")
    );
}
