//! Configuration files of the live system (issue #9): the arm (`arm.toml`) and the taught goal
//! (`goal.toml`). Errors name the file, the key and the line.
