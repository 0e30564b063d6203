"""In-process plant simulator: follower dynamics, disturbances, saturation, leader."""
