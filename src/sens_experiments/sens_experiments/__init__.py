"""Monte Carlo campaigns, reports and figures: what the user does with the system."""
