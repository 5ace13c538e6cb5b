// The task suite's dimensions and thresholds, shared by the scene (MJCF), the episode
// randomisation, the success checks and the scripted expert. Metres unless stated otherwise.
#pragma once

namespace pmp::sim {

// --- Objects (free bodies) ------------------------------------------------------------------
inline constexpr double kBlockHalf = 0.02;   ///< block half size (4 cm cube)
inline constexpr double kSmallHalf = 0.018;  ///< stack_blocks' small block (3.6 cm)
inline constexpr double kLargeHalf = 0.035;  ///< stack_blocks' large block (7 cm)
inline constexpr double kCylR = 0.02, kCylHalf = 0.025;
inline constexpr double kBallR = 0.022;
inline constexpr double kHexR = 0.024, kHexHalf = 0.022;  ///< circumradius, half height
inline constexpr double kTriR = 0.03, kTriHalf = 0.02;    ///< circumradius, half height

// --- Fixtures -------------------------------------------------------------------------------
inline constexpr double kPadR = 0.05;  ///< target pad radius
/// A button cap's top at rest (its joint at 0): the base's 0.024 plus the cap's 0.02 in the MJCF.
inline constexpr double kButtonTop = 0.044;
/// Cap travel (joint value, below 0) past which a button counts as pressed.
inline constexpr double kButtonPress = -0.008;
/// The drawer slide joint's range, 0..kDrawerTravel: how far the drawer can open at most.
inline constexpr double kDrawerTravel = 0.16;
inline constexpr double kDrawerOpen = 0.10;    ///< open_drawer succeeds past this opening
inline constexpr double kDrawerClosed = 0.02;  ///< close_drawer succeeds below this opening

// --- Gripper --------------------------------------------------------------------------------
inline constexpr double kTcpInHand = 0.1034;  ///< TCP site past the hand flange
/// The fingertips reach this far past the TCP (finger bodies at 0.0584 in the hand, 0.05 long).
inline constexpr double kFingertipBeyondTcp = 0.005;

// --- The scripted expert's waypoints (TCP heights above the table unless stated) ---------------
inline constexpr double kPickApproachZ = 0.12;    ///< hover above an object before going down
inline constexpr double kPickLiftZ = 0.2;         ///< lift a grasped object to
inline constexpr double kMinGraspZ = 0.016;       ///< never grasp lower (fingers off the table)
inline constexpr double kPlaceHoverAbove = 0.08;  ///< hover above the drop height before lowering
inline constexpr double kPlaceReleaseAbove = 0.006;  ///< release this far above resting contact
inline constexpr double kPlaceRetreatAbove = 0.15;   ///< retreat to this far above the goal's top
inline constexpr double kPadTopZ = 0.002;            ///< a pad's top, for placing onto it
inline constexpr double kHandleApproachZ = 0.22;     ///< hover above the drawer handle
inline constexpr double kHandleGraspZ = 0.13;        ///< grasp the handle post (centre 0.128)
/// The expert pulls the drawer to this opening (of kDrawerTravel; past kDrawerOpen), plus noise.
inline constexpr double kDrawerPullTo = 0.14;
/// The expert pushes the drawer this far past its closed position (the joint limit stops it).
inline constexpr double kDrawerPushPast = 0.02;
inline constexpr double kButtonApproachZ = 0.14;  ///< hover above the named button
inline constexpr double kButtonPrePressZ = 0.08;  ///< slow down from here to the cap
/// How far below the cap's resting top the fingertips press (the cap latches at 8 mm).
inline constexpr double kButtonPressDepth = 0.013;
inline constexpr double kButtonRetreatZ = 0.15;  ///< back up after pressing

}  // namespace pmp::sim
