//! PX4 flight modes as they travel in HEARTBEAT.custom_mode and DO_SET_MODE, and
//! ArduPilot Copter's mode numbers.
//!
//! PX4 packs its mode as `main_mode << 16 | sub_mode << 24` (px4_custom_mode.h);
//! OFFBOARD is main mode 6 (custom_mode 393216 = 0x0006_0000), requested with
//! `MAV_CMD_DO_SET_MODE(param1 = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, param2 = 6)`.
//! An idle PX4 reports AUTO.LOITER (0x0304_0000).

/// HEARTBEAT base_mode flags (MAV_MODE_FLAG).
pub mod flags {
    /// Custom mode is valid.
    pub const CUSTOM_MODE_ENABLED: u8 = 1;
    /// Autonomous mode.
    pub const AUTO_ENABLED: u8 = 4;
    /// Guided mode.
    pub const GUIDED_ENABLED: u8 = 8;
    /// Stabilised.
    pub const STABILIZE_ENABLED: u8 = 16;
    /// Manual input enabled.
    pub const MANUAL_INPUT_ENABLED: u8 = 64;
    /// Motors armed.
    pub const SAFETY_ARMED: u8 = 128;
}

/// PX4 main modes (px4_custom_mode.h).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum MainMode {
    /// Manual.
    Manual = 1,
    /// Altitude control.
    Altctl = 2,
    /// Position control.
    Posctl = 3,
    /// Auto (see [`AutoSubMode`]).
    Auto = 4,
    /// Acro.
    Acro = 5,
    /// Offboard.
    Offboard = 6,
    /// Stabilized.
    Stabilized = 7,
}

/// PX4 AUTO sub modes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum AutoSubMode {
    /// Ready.
    Ready = 1,
    /// Take-off.
    Takeoff = 2,
    /// Loiter (hold).
    Loiter = 3,
    /// Mission.
    Mission = 4,
    /// Return to launch.
    Rtl = 5,
    /// Land.
    Land = 6,
}

/// A PX4 mode: main mode plus sub mode (0 when the main mode has none).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Px4Mode {
    /// Main mode number.
    pub main: u8,
    /// Sub mode number.
    pub sub: u8,
}

impl Px4Mode {
    /// OFFBOARD.
    pub const OFFBOARD: Px4Mode = Px4Mode { main: 6, sub: 0 };
    /// AUTO.LOITER (hold; PX4's idle mode).
    pub const LOITER: Px4Mode = Px4Mode { main: 4, sub: 3 };
    /// AUTO.LAND.
    pub const LAND: Px4Mode = Px4Mode { main: 4, sub: 6 };
    /// AUTO.TAKEOFF.
    pub const TAKEOFF: Px4Mode = Px4Mode { main: 4, sub: 2 };
    /// POSCTL.
    pub const POSCTL: Px4Mode = Px4Mode { main: 3, sub: 0 };

    /// HEARTBEAT.custom_mode of this mode.
    pub fn custom_mode(self) -> u32 {
        (self.main as u32) << 16 | (self.sub as u32) << 24
    }

    /// The mode in a HEARTBEAT.custom_mode.
    pub fn from_custom_mode(custom_mode: u32) -> Px4Mode {
        Px4Mode {
            main: ((custom_mode >> 16) & 0xFF) as u8,
            sub: ((custom_mode >> 24) & 0xFF) as u8,
        }
    }

    /// The HEARTBEAT.base_mode PX4 reports with this mode (observed: armed OFFBOARD is
    /// 0x91 = armed | stabilise | custom).
    pub fn base_mode(self, armed: bool) -> u8 {
        let mut b = flags::CUSTOM_MODE_ENABLED | flags::STABILIZE_ENABLED;
        if self.main == MainMode::Auto as u8 {
            b |= flags::AUTO_ENABLED | flags::GUIDED_ENABLED;
        }
        if self.main == MainMode::Posctl as u8 || self.main == MainMode::Altctl as u8 {
            b |= flags::MANUAL_INPUT_ENABLED;
        }
        if armed {
            b |= flags::SAFETY_ARMED;
        }
        b
    }

    /// A short name ("OFFBOARD", "AUTO.LOITER", …).
    pub fn name(self) -> String {
        match (self.main, self.sub) {
            (1, _) => "MANUAL".into(),
            (2, _) => "ALTCTL".into(),
            (3, _) => "POSCTL".into(),
            (4, 1) => "AUTO.READY".into(),
            (4, 2) => "AUTO.TAKEOFF".into(),
            (4, 3) => "AUTO.LOITER".into(),
            (4, 4) => "AUTO.MISSION".into(),
            (4, 5) => "AUTO.RTL".into(),
            (4, 6) => "AUTO.LAND".into(),
            (5, _) => "ACRO".into(),
            (6, _) => "OFFBOARD".into(),
            (7, _) => "STABILIZED".into(),
            (m, s) => format!("PX4({m}.{s})"),
        }
    }
}

/// ArduPilot Copter mode numbers (HEARTBEAT.custom_mode, DO_SET_MODE param2).
pub mod ardupilot {
    /// STABILIZE.
    pub const STABILIZE: u32 = 0;
    /// LOITER.
    pub const LOITER: u32 = 5;
    /// GUIDED: follows SET_POSITION_TARGET_LOCAL_NED.
    pub const GUIDED: u32 = 4;
    /// LAND.
    pub const LAND: u32 = 9;
    /// BRAKE (stop and hold).
    pub const BRAKE: u32 = 17;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn custom_mode_by_hand() {
        assert_eq!(Px4Mode::OFFBOARD.custom_mode(), 393_216);
        assert_eq!(Px4Mode::OFFBOARD.custom_mode(), 0x0006_0000);
        assert_eq!(Px4Mode::LOITER.custom_mode(), 0x0304_0000);
        assert_eq!(Px4Mode::LAND.custom_mode(), 0x0604_0000);
        for m in [
            Px4Mode::OFFBOARD,
            Px4Mode::LOITER,
            Px4Mode::LAND,
            Px4Mode::POSCTL,
        ] {
            assert_eq!(Px4Mode::from_custom_mode(m.custom_mode()), m);
        }
        assert_eq!(Px4Mode::from_custom_mode(0x0304_0000).name(), "AUTO.LOITER");
    }

    #[test]
    fn base_mode_matches_px4() {
        assert_eq!(Px4Mode::OFFBOARD.base_mode(true), 0x91);
        assert_eq!(Px4Mode::OFFBOARD.base_mode(false), 0x11);
        assert_eq!(Px4Mode::LOITER.base_mode(true) & flags::SAFETY_ARMED, 128);
    }
}
