//! Logging shim (embassy's pattern): `defmt` on the device, `log` on host and simulator builds,
//! nothing when neither feature is on. Format strings stay in the common subset (`{}`, `{:?}`, `{:x}`).
#![allow(unused_macros)]

macro_rules! mlog {
    ($lvl:ident, $fmt:literal $(, $arg:expr)* $(,)?) => {{
        #[cfg(feature = "defmt")]
        ::defmt::$lvl!($fmt $(, $arg)*);
        #[cfg(feature = "log")]
        ::log::$lvl!($fmt $(, $arg)*);
        #[cfg(not(any(feature = "defmt", feature = "log")))]
        {
            $( let _ = &$arg; )*
        }
    }};
}

macro_rules! trace { ($($t:tt)*) => { mlog!(trace, $($t)*) }; }
macro_rules! debug { ($($t:tt)*) => { mlog!(debug, $($t)*) }; }
macro_rules! info { ($($t:tt)*) => { mlog!(info, $($t)*) }; }
macro_rules! warn { ($($t:tt)*) => { mlog!(warn, $($t)*) }; }
macro_rules! error { ($($t:tt)*) => { mlog!(error, $($t)*) }; }
