"""Radar signal processing: range profiles, panoramic maps, odometry, landmarks."""
