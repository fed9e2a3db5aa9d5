"""wmr_control: trajectory tracking for differential-drive robots without a motor controller."""
