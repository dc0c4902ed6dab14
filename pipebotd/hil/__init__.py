"""pipebot-hil: the emulated robot and site a dry-run flies against (the daemon never loads it)."""
