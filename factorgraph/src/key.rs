//! Typed symbol keys: a character, an optional label (a robot) and an index.

use crate::{FactorGraphError, Result};
use std::fmt;

/// A variable's name: a character, an optional label and an index, packed in a `u64`.
///
/// Prints as the paper writes it: `Key::symbol('x', 3)` is `x3`; with a label (a robot
/// number 1-255) `Key::labeled('l', 2, 17)` is `lB17` (labels 1-26 print as `A`-`Z`, larger
/// ones as `<n>`). Keys order by character, then label, then index.
#[derive(Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct Key(u64);

impl Key {
    /// Largest index a key can hold (48 bits).
    pub const MAX_INDEX: u64 = (1 << 48) - 1;

    /// A key from an ASCII character and an index.
    ///
    /// # Panics
    /// If `c` is not ASCII or `index > MAX_INDEX`; for data from outside use [`Key::try_symbol`].
    pub const fn symbol(c: char, index: u64) -> Key {
        assert!(c.is_ascii() && index <= Self::MAX_INDEX, "invalid key");
        Key(((c as u64) << 56) | index)
    }

    /// A labeled key, e.g. robot 2's copy of landmark 17: `Key::labeled('l', 2, 17)` is `lB17`.
    ///
    /// # Panics
    /// As [`Key::symbol`]; for data from outside use [`Key::try_labeled`].
    pub const fn labeled(c: char, label: u8, index: u64) -> Key {
        assert!(c.is_ascii() && index <= Self::MAX_INDEX, "invalid key");
        Key(((c as u64) << 56) | ((label as u64) << 48) | index)
    }

    /// [`Key::symbol`] without panicking.
    ///
    /// # Errors
    /// [`FactorGraphError::InvalidKey`] if `c` is not ASCII or the index is too large.
    pub fn try_symbol(c: char, index: u64) -> Result<Key> {
        Self::try_labeled(c, 0, index)
    }

    /// [`Key::labeled`] without panicking.
    ///
    /// # Errors
    /// [`FactorGraphError::InvalidKey`] if `c` is not ASCII or the index is too large.
    pub fn try_labeled(c: char, label: u8, index: u64) -> Result<Key> {
        if !c.is_ascii() {
            return Err(FactorGraphError::InvalidKey(format!("character {c:?} is not ASCII")));
        }
        if index > Self::MAX_INDEX {
            return Err(FactorGraphError::InvalidKey(format!("index {index} exceeds {}", Self::MAX_INDEX)));
        }
        Ok(Key(((c as u64) << 56) | ((label as u64) << 48) | index))
    }

    /// The character.
    pub fn chr(self) -> char {
        ((self.0 >> 56) as u8) as char
    }

    /// The label (0 when unlabeled).
    pub fn label(self) -> u8 {
        ((self.0 >> 48) & 0xff) as u8
    }

    /// The index.
    pub fn index(self) -> u64 {
        self.0 & Self::MAX_INDEX
    }

    /// The packed representation.
    pub fn raw(self) -> u64 {
        self.0
    }
}

impl fmt::Display for Key {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.chr())?;
        match self.label() {
            0 => {}
            l @ 1..=26 => write!(f, "{}", (b'A' + l - 1) as char)?,
            l => write!(f, "<{l}>")?,
        }
        write!(f, "{}", self.index())
    }
}

impl fmt::Debug for Key {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        fmt::Display::fmt(self, f)
    }
}

/// Shorthand for a pose key: `X(3)` is `x3`.
#[allow(non_snake_case)]
pub const fn X(index: u64) -> Key {
    Key::symbol('x', index)
}

/// Shorthand for a landmark key: `L(7)` is `l7`.
#[allow(non_snake_case)]
pub const fn L(index: u64) -> Key {
    Key::symbol('l', index)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn display_and_order() {
        assert_eq!(X(3).to_string(), "x3");
        assert_eq!(Key::labeled('l', 2, 17).to_string(), "lB17");
        assert_eq!(Key::labeled('t', 30, 0).to_string(), "t<30>0");
        assert!(L(5) < X(0));
        assert!(X(2) < X(10));
        assert!(Key::labeled('x', 1, 0) > X(1_000));
        let k = Key::labeled('l', 9, 12345);
        assert_eq!((k.chr(), k.label(), k.index()), ('l', 9, 12345));
    }

    #[test]
    fn invalid_keys_are_errors() {
        assert!(Key::try_symbol('é', 1).is_err());
        assert!(Key::try_symbol('x', Key::MAX_INDEX + 1).is_err());
        assert_eq!(Key::try_symbol('x', 4), Ok(X(4)));
    }
}
