//! Settings' defaults written once: in the clap attributes of a settings struct, which
//! `--help` shows and the command line parses; `Default` takes them from there.

/// The value of the settings `T` when no flag is given. Panics if a field has no default
/// (a programming error, caught by the configs' tests).
pub fn parsed<T: clap::Args + clap::FromArgMatches>() -> T {
    let command = T::augment_args(clap::Command::new("defaults").no_binary_name(true));
    let matches = command
        .try_get_matches_from(std::iter::empty::<&str>())
        .expect("every setting has a default");
    T::from_arg_matches(&matches).expect("every setting has a default")
}

/// Whether `settings` are the defaults (a sweep's settings hash leaves such a learner's
/// out, so that the grids made before it keep their hash).
pub fn is_default<T: Default + PartialEq>(settings: &T) -> bool {
    *settings == T::default()
}

/// That the setting `name` (its flag) is in `range`.
pub fn check_range(
    name: &str,
    value: usize,
    range: std::ops::RangeInclusive<usize>,
) -> crate::error::Result<()> {
    if range.contains(&value) {
        return Ok(());
    }
    Err(crate::error::Error::Invalid(format!(
        "{name} must be from {} to {}, got {value}",
        range.start(),
        range.end()
    )))
}

/// `impl Default` for settings structs whose defaults are their clap attributes'.
macro_rules! default_from_args {
    ($($settings:ty),+ $(,)?) => {$(
        impl Default for $settings {
            /// The defaults of the `#[arg]` attributes.
            fn default() -> Self {
                $crate::defaults::parsed()
            }
        }
    )+};
}
pub(crate) use default_from_args;
