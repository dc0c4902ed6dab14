"""pipebot-log: review pipebotd's MCAP recordings."""
