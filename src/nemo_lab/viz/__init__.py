"""Pictures: forecast figures like the paper's (figures) and forecasts drawn on video (overlay)."""
