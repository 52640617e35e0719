"""Static operator console served by ``softmag serve`` (no CDN: the lab may be offline)."""
