//! Who this board is: the configuration word (address, mode, baud), the unique id and the
//! reset cause.

use joint_fw::settings::{Settings, SettingsError, CONFIG_WORD_FLASH_ADDR};
use protocol::v2::ResetCause;
use stm32f4::stm32f405 as pac;

use crate::safety::ResetRecord;

/// Reads the configuration word from flash sector 11 (see `joint_fw::settings`).
pub fn config_word() -> u32 {
    // SAFETY: an aligned word inside the on-chip flash, which is always mapped and readable.
    unsafe { core::ptr::read_volatile(CONFIG_WORD_FLASH_ADDR as *const u32) }
}

/// The settings from the configuration word. An erased word (never configured) gives the
/// build-time default, v2 at address 1 and 1 Mbaud, or the word in the
/// `JOINT_FW_DEFAULT_CONFIG` environment variable at build time (hex, e.g. `4A573003`).
pub fn settings(word: u32) -> Result<Settings, SettingsError> {
    match Settings::from_word(word) {
        Err(SettingsError::Erased) => {
            let default = option_env!("JOINT_FW_DEFAULT_CONFIG")
                .and_then(|s| u32::from_str_radix(s.trim_start_matches("0x"), 16).ok());
            match default {
                Some(w) => Settings::from_word(w),
                None => Ok(Settings::v2(1)),
            }
        }
        r => r,
    }
}

/// Why the MCU reset, from RCC_CSR (which is then cleared with RMVF) and the reset record a
/// panic or fault handler left ([`crate::safety`]). The watchdog flags win (the firmware hung,
/// whatever else happened); a record counts as a software reset, which is how the QEMU
/// build, whose RCC reads 0, still reports a reset after a panic. Nothing at all: `Unknown`
/// (QEMU after a reset from its monitor).
pub fn reset_cause(rcc: &pac::RCC, record: Option<ResetRecord>) -> ResetCause {
    let csr = rcc.csr().read().bits();
    rcc.csr()
        .modify(|r, w| unsafe { w.bits(r.bits() | (1 << 24)) }); // RMVF
    cause_from(csr, record.is_some())
}

/// RCC_CSR flags: IWDGRSTF, WWDGRSTF, SFTRSTF, PORRSTF, PINRSTF, BORRSTF.
fn cause_from(csr: u32, software_record: bool) -> ResetCause {
    const IWDG: u32 = 1 << 29;
    const WWDG: u32 = 1 << 30;
    const SFT: u32 = 1 << 28;
    const POR: u32 = 1 << 27;
    const PIN: u32 = 1 << 26;
    const BOR: u32 = 1 << 25;
    if csr & (IWDG | WWDG) != 0 {
        ResetCause::Watchdog
    } else if csr & SFT != 0 || software_record {
        ResetCause::Software
    } else if csr & (POR | BOR) != 0 {
        ResetCause::PowerOn
    } else if csr & PIN != 0 {
        // Every internal reset also pulls NRST, so PINRSTF alone means the pin itself.
        ResetCause::Pin
    } else {
        ResetCause::Unknown
    }
}

/// A 32-bit board id: the 96-bit unique device id folded by XOR. QEMU does not map the UID
/// area, so the `qemu` build derives the id from the configuration word instead.
pub fn board_id(word: u32) -> u32 {
    if cfg!(feature = "qemu") {
        0x0E_0000 ^ word
    } else {
        const UID: u32 = 0x1FFF_7A10;
        // SAFETY: the factory-programmed UID words are always readable on the STM32F405.
        unsafe {
            core::ptr::read_volatile(UID as *const u32)
                ^ core::ptr::read_volatile((UID + 4) as *const u32)
                ^ core::ptr::read_volatile((UID + 8) as *const u32)
        }
    }
}
