//! `vservo board-config`: the configuration word of a joint board (address, protocol mode, baud
//! rate), as the firmware reads it from flash (`joint_fw::settings`). It prints the word and,
//! with `--out`, writes its four little-endian bytes for `probe-rs download` (or QEMU's
//! `-device loader`); `--decode` reads a word back.

use std::path::PathBuf;

use anyhow::{anyhow, bail, Context};
use joint_fw::settings::{Mode, Settings, CONFIG_WORD_FLASH_ADDR};

/// The protocol mode a board starts in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ModeArg {
    /// Bus protocol v2.
    V2,
    /// The PIC byte protocol, reference wiring: the board hears only the host.
    Legacy,
    /// The PIC byte protocol on one shared pair: the board hears the other boards' replies.
    LegacyShared,
}

/// Arguments of `vservo board-config`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Bus address 1..=15 (the link number in legacy mode).
    #[arg(long, required_unless_present = "decode")]
    pub address: Option<u8>,
    /// Protocol mode.
    #[arg(long, value_enum, default_value = "v2")]
    pub mode: ModeArg,
    /// Baud rate: 115200, 250000, 500000, 1000000, 2000000 or 3000000 (legacy: 115200).
    /// Default: 1000000 for v2, 115200 for legacy.
    #[arg(long)]
    pub baud: Option<u32>,
    /// Write the word's four bytes (little-endian) to this file.
    #[arg(long, conflicts_with = "decode")]
    pub out: Option<PathBuf>,
    /// Decode a configuration word instead (hex, e.g. 0x4A573003).
    #[arg(long, conflicts_with_all = ["address", "baud", "out"])]
    pub decode: Option<String>,
}

/// The settings `args` ask for.
fn settings(args: &Args) -> anyhow::Result<Settings> {
    let address = args
        .address
        .ok_or_else(|| anyhow!("--address is required"))?;
    let mut s = match args.mode {
        ModeArg::V2 => Settings::v2(address),
        ModeArg::Legacy => Settings::legacy(address, false),
        ModeArg::LegacyShared => Settings::legacy(address, true),
    };
    if let Some(b) = args.baud {
        s.baud = b;
    }
    Ok(s)
}

fn describe(s: &Settings) -> String {
    let mode = match s.mode {
        Mode::V2 => "v2",
        Mode::Legacy { shared_pair: false } => "legacy (reference wiring)",
        Mode::Legacy { shared_pair: true } => "legacy on a shared pair",
    };
    format!("address {}, {mode}, {} baud", s.address, s.baud)
}

/// The word for `args` (or the settings of `--decode`'s word), as lines to print.
pub fn lines(args: &Args) -> anyhow::Result<Vec<String>> {
    if let Some(text) = &args.decode {
        let hex = text
            .trim()
            .trim_start_matches("0x")
            .trim_start_matches("0X");
        let word = u32::from_str_radix(&hex.replace('_', ""), 16)
            .with_context(|| format!("--decode {text}: not a 32-bit hex word"))?;
        let s = Settings::from_word(word).map_err(|e| anyhow!("--decode {text}: {e}"))?;
        return Ok(vec![format!("{word:#010X}: {}", describe(&s))]);
    }
    let s = settings(args)?;
    if matches!(s.mode, Mode::Legacy { .. }) && s.baud != protocol::legacy::BAUD {
        bail!(
            "--baud {}: legacy boards run at {} baud",
            s.baud,
            protocol::legacy::BAUD
        );
    }
    let word = s.to_word().map_err(|e| anyhow!("{e}"))?;
    let mut out = vec![format!("{word:#010X}: {}", describe(&s))];
    if let Some(path) = &args.out {
        std::fs::write(path, word.to_le_bytes())
            .with_context(|| format!("cannot write {}", path.display()))?;
        out.push(format!(
            "wrote {} (4 bytes, little-endian); flash it with\n  probe-rs download --chip STM32F405RGTx --binary-format bin --base-address {CONFIG_WORD_FLASH_ADDR:#010X} {}",
            path.display(),
            path.display()
        ));
    }
    Ok(out)
}

/// Runs `vservo board-config`.
pub fn run(args: Args) -> anyhow::Result<()> {
    for l in lines(&args)? {
        println!("{l}");
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(address: Option<u8>, mode: ModeArg, baud: Option<u32>) -> Args {
        Args {
            address,
            mode,
            baud,
            out: None,
            decode: None,
        }
    }

    #[test]
    fn the_words_of_the_hardware_guide() {
        let l = lines(&args(Some(3), ModeArg::V2, None)).unwrap();
        assert_eq!(l[0], "0x4A573003: address 3, v2, 1000000 baud");
        let l = lines(&args(Some(5), ModeArg::Legacy, None)).unwrap();
        assert_eq!(
            l[0],
            "0x4A570105: address 5, legacy (reference wiring), 115200 baud"
        );
        let l = lines(&args(Some(2), ModeArg::LegacyShared, None)).unwrap();
        assert!(l[0].starts_with("0x4A570202:"), "{}", l[0]);
    }

    #[test]
    fn the_file_holds_the_word_little_endian_and_decodes_back() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("cfg.bin");
        let mut a = args(Some(3), ModeArg::V2, Some(500_000));
        a.out = Some(path.clone());
        let l = lines(&a).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        let word = u32::from_le_bytes(bytes.try_into().unwrap());
        assert_eq!(word, 0x4A57_2003);
        assert!(l[1].contains("--base-address 0x080E0000"), "{}", l[1]);
        let mut d = args(None, ModeArg::V2, None);
        d.decode = Some(format!("{word:#x}"));
        assert_eq!(
            lines(&d).unwrap(),
            ["0x4A572003: address 3, v2, 500000 baud"]
        );
    }

    #[test]
    fn bad_settings_and_words_are_errors_that_say_why() {
        let e = lines(&args(Some(0), ModeArg::V2, None)).unwrap_err();
        assert!(e.to_string().contains("address"), "{e}");
        let e = lines(&args(Some(16), ModeArg::V2, None)).unwrap_err();
        assert!(e.to_string().contains("address"), "{e}");
        let e = lines(&args(Some(1), ModeArg::V2, Some(9600))).unwrap_err();
        assert!(e.to_string().contains("9600"), "{e}");
        let e = lines(&args(Some(1), ModeArg::Legacy, Some(1_000_000))).unwrap_err();
        assert!(e.to_string().contains("115200"), "{e}");
        let mut d = args(None, ModeArg::V2, None);
        d.decode = Some("0x12345678".into());
        assert!(lines(&d).unwrap_err().to_string().contains("magic"));
        d.decode = Some("zz".into());
        assert!(lines(&d).unwrap_err().to_string().contains("hex"));
    }
}
