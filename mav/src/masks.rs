//! `type_mask` values of the setpoints Starling streams.
//!
//! SET_POSITION_TARGET_LOCAL_NED's mask says which fields to *ignore*: bits 0–2
//! position, 3–5 velocity, 6–8 acceleration, 9 force, 10 yaw, 11 yaw rate.
//! SET_ATTITUDE_TARGET's: bits 0–2 body rates, 6 thrust, 7 attitude.

/// Velocity + yaw rate: ignore position (0x007), acceleration (0x1C0) and yaw (0x400)
/// = 0x05C7 (1479), as PX4 and ArduPilot expect.
pub const VELOCITY_YAW_RATE: u16 = 0x05C7;

/// Velocity + absolute yaw: ignore position, acceleration and yaw rate (0x800) = 0x09C7.
pub const VELOCITY_YAW: u16 = 0x09C7;

/// Position + absolute yaw: ignore velocity (0x038), acceleration (0x1C0) and yaw rate
/// (0x800) = 0x09F8, the position hold PX4 and ArduPilot fly in OFFBOARD / GUIDED.
pub const POSITION_YAW: u16 = 0x09F8;

/// Position only, yaw and yaw rate ignored too (0x400 + 0x800) = 0x0DF8.
pub const POSITION: u16 = 0x0DF8;

/// Attitude + thrust, body rates ignored (bits 0–2) = 0x07.
pub const ATTITUDE_THRUST: u8 = 0x07;

/// Whether a SET_POSITION_TARGET_LOCAL_NED mask commands velocity only (position and
/// acceleration ignored, velocity used), with yaw either absolute or as a rate.
pub fn is_velocity_only(mask: u16) -> bool {
    mask & 0x1FF == 0x1C7
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn masks_by_hand() {
        // 1 + 2 + 4 (position) + 64 + 128 + 256 (acceleration) + 1024 (yaw) = 1479.
        assert_eq!(VELOCITY_YAW_RATE, 1479);
        assert_eq!(VELOCITY_YAW, 1 + 2 + 4 + 64 + 128 + 256 + 2048);
        assert!(is_velocity_only(VELOCITY_YAW_RATE));
        assert!(is_velocity_only(VELOCITY_YAW));
        assert!(!is_velocity_only(0x0FF8)); // position only
                                            // 8 + 16 + 32 (velocity) + 64 + 128 + 256 (acceleration) + 2048 (yaw rate) = 2552.
        assert_eq!(POSITION_YAW, 2552);
        assert_eq!(POSITION, 2552 + 1024);
        assert!(!is_velocity_only(POSITION_YAW));
    }
}
