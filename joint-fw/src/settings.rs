//! Per-board settings that do not travel over the bus: address, protocol mode, baud rate.
//!
//! One firmware image serves every joint, so these come from a 32-bit **configuration word**
//! stored outside the image: on a real board in the first word of the last flash sector
//! ([`CONFIG_WORD_FLASH_ADDR`], written once with probe-rs), under QEMU in the same place,
//! written at start-up by `-device loader` (see `joint-fw/README.md`). Erased flash
//! (0xFFFF_FFFF) means "not configured" and the binary falls back to its build-time default.
//!
//! Layout: `0x4A57_0000 | baud << 12 | mode << 8 | address` ("JW" in the top half).

use core::fmt;

/// Where the binary reads the configuration word: flash sector 11 of the STM32F405RG
/// (128 KiB at 0x080E_0000), which the firmware image never uses (see `memory.x`).
pub const CONFIG_WORD_FLASH_ADDR: u32 = 0x080E_0000;

/// Top 16 bits of a valid configuration word.
pub const CONFIG_MAGIC: u32 = 0x4A57_0000;

/// Which protocol a board speaks on its bus.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// Bus protocol v2 (`protocol::v2`).
    V2,
    /// The PIC byte protocol (`protocol::legacy`), so the board can replace a PIC18F1220 board.
    Legacy {
        /// The board hears the other boards' replies (one shared half-duplex pair) and must skip
        /// them; `false` is the reference wiring, where boards hear only the host.
        shared_pair: bool,
    },
}

/// Baud rates a configuration word can select (4-bit code).
pub const BAUD_RATES: [u32; 6] = [115_200, 250_000, 500_000, 1_000_000, 2_000_000, 3_000_000];

/// What a board needs to know about itself before it hears anything.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Settings {
    /// Bus address 1..=15 (the legacy `link` in legacy mode).
    pub address: u8,
    /// Protocol.
    pub mode: Mode,
    /// Line rate, for the sync-slot length (legacy mode always runs at 115200).
    pub baud: u32,
}

impl Settings {
    /// Settings for a v2 board at `address`, 1 Mbaud.
    pub const fn v2(address: u8) -> Self {
        Settings {
            address,
            mode: Mode::V2,
            baud: 1_000_000,
        }
    }

    /// Settings for a legacy board at `link`, 115200 baud.
    pub const fn legacy(link: u8, shared_pair: bool) -> Self {
        Settings {
            address: link,
            mode: Mode::Legacy { shared_pair },
            baud: protocol::legacy::BAUD,
        }
    }

    /// The configuration word for these settings (see the module docs for the layout).
    pub fn to_word(&self) -> Result<u32, SettingsError> {
        self.check()?;
        let baud = BAUD_RATES
            .iter()
            .position(|&b| b == self.baud)
            .ok_or(SettingsError::Baud(self.baud))? as u32;
        let mode = match self.mode {
            Mode::V2 => 0,
            Mode::Legacy { shared_pair: false } => 1,
            Mode::Legacy { shared_pair: true } => 2,
        };
        Ok(CONFIG_MAGIC | baud << 12 | mode << 8 | self.address as u32)
    }

    /// Parses a configuration word.
    pub fn from_word(word: u32) -> Result<Self, SettingsError> {
        if word == u32::MAX {
            return Err(SettingsError::Erased);
        }
        if word & 0xFFFF_0000 != CONFIG_MAGIC {
            return Err(SettingsError::Magic(word));
        }
        let address = (word & 0xFF) as u8;
        let mode = match (word >> 8) & 0xF {
            0 => Mode::V2,
            1 => Mode::Legacy { shared_pair: false },
            2 => Mode::Legacy { shared_pair: true },
            m => return Err(SettingsError::Mode(m as u8)),
        };
        let code = ((word >> 12) & 0xF) as usize;
        let baud = *BAUD_RATES
            .get(code)
            .ok_or(SettingsError::BaudCode(code as u8))?;
        let s = Settings {
            address,
            mode,
            baud,
        };
        s.check()?;
        Ok(s)
    }

    fn check(&self) -> Result<(), SettingsError> {
        if !(1..=protocol::v2::MAX_ADDRESS).contains(&self.address) {
            return Err(SettingsError::Address(self.address));
        }
        Ok(())
    }
}

/// Why a configuration word was rejected.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SettingsError {
    /// The word is erased flash (0xFFFF_FFFF): never configured.
    Erased,
    /// The top half is not 0x4A57.
    Magic(u32),
    /// Address outside 1..=15.
    Address(u8),
    /// Unknown mode code.
    Mode(u8),
    /// Unknown baud-rate code.
    BaudCode(u8),
    /// A baud rate with no code.
    Baud(u32),
}

impl fmt::Display for SettingsError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SettingsError::Erased => write!(f, "configuration word is erased (0xFFFFFFFF)"),
            SettingsError::Magic(w) => {
                write!(f, "configuration word {w:#010x} lacks the 0x4A57 magic")
            }
            SettingsError::Address(a) => write!(f, "board address {a} is outside 1..=15"),
            SettingsError::Mode(m) => write!(f, "mode code {m} is not 0 (v2), 1 or 2 (legacy)"),
            SettingsError::BaudCode(c) => write!(f, "baud code {c} is not 0..=5"),
            SettingsError::Baud(b) => write!(f, "baud rate {b} cannot be configured"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn words_round_trip_and_known_value() {
        let s = Settings::v2(3);
        assert_eq!(s.to_word(), Ok(0x4A57_3003));
        for s in [
            Settings::v2(1),
            Settings::legacy(6, false),
            Settings::legacy(15, true),
        ] {
            assert_eq!(Settings::from_word(s.to_word().unwrap()), Ok(s));
        }
    }

    #[test]
    fn bad_words_are_named() {
        assert_eq!(Settings::from_word(u32::MAX), Err(SettingsError::Erased));
        assert_eq!(
            Settings::from_word(0x1234_0001),
            Err(SettingsError::Magic(0x1234_0001))
        );
        assert_eq!(
            Settings::from_word(0x4A57_0010),
            Err(SettingsError::Address(16))
        );
        assert_eq!(
            Settings::from_word(0x4A57_0301),
            Err(SettingsError::Mode(3))
        );
        assert_eq!(
            Settings::from_word(0x4A57_9001),
            Err(SettingsError::BaudCode(9))
        );
        assert_eq!(Settings::v2(0).to_word(), Err(SettingsError::Address(0)));
    }
}
