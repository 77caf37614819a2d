"""The study's bookkeeping: protocol, schedules, layouts, folder, attempts, integrity, surveys."""
