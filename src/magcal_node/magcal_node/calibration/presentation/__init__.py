"""Text for people: the summary, numbers to their precision, advice."""
