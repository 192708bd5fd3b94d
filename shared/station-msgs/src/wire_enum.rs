//! One macro for the enums that travel as a `u32` code inside `#[repr(C)]` messages: the enum
//! with explicit codes, `code()`, `from_code()` (an unknown code is `None`, never a panic: a
//! process of another build may send one) and `label()` for status tables, from one list.

/// `wire_enum! { /// docs  pub enum Name { /// docs  Variant = code => "label", ... } }`
#[macro_export]
macro_rules! wire_enum {
    (
        $(#[$meta:meta])*
        pub enum $name:ident {
            $(
                $(#[$vmeta:meta])*
                $variant:ident = $code:literal => $label:literal
            ),+ $(,)?
        }
    ) => {
        $(#[$meta])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
        #[repr(u32)]
        pub enum $name {
            $(
                $(#[$vmeta])*
                $variant = $code,
            )+
        }

        impl $name {
            /// Every variant, in declaration order.
            pub const ALL: &'static [$name] = &[$($name::$variant),+];

            /// The code this variant travels as.
            pub const fn code(self) -> u32 {
                self as u32
            }

            /// The variant of a code; `None` for a code this build does not know.
            pub const fn from_code(code: u32) -> Option<Self> {
                match code {
                    $($code => Some($name::$variant),)+
                    _ => None,
                }
            }

            /// What status tables and logs print.
            pub const fn label(self) -> &'static str {
                match self {
                    $($name::$variant => $label,)+
                }
            }

            /// The variant a station file or a command line names by its label; `None` for
            /// another word.
            pub fn from_label(label: &str) -> Option<Self> {
                Self::ALL.iter().copied().find(|v| v.label() == label)
            }
        }
    };
}

#[cfg(test)]
mod tests {
    wire_enum! {
        /// A test enum.
        pub enum Colour {
            Red = 1 => "red",
            /// With a doc comment.
            Green = 7 => "green",
        }
    }

    #[test]
    fn codes_round_trip_and_unknown_codes_are_none() {
        for c in Colour::ALL {
            assert_eq!(Colour::from_code(c.code()), Some(*c));
        }
        assert_eq!(Colour::Green.code(), 7);
        assert_eq!(Colour::Green.label(), "green");
        assert_eq!(Colour::from_code(2), None);
        assert_eq!(Colour::from_label("green"), Some(Colour::Green));
        assert_eq!(Colour::from_label("Green"), None);
    }
}
