"""The wrinkle-statistics library: entries, stores and operators. Never imports Qt."""

from stats_library.statistics import WrinkleStatistics, StatisticsError

__all__ = ["WrinkleStatistics", "StatisticsError"]
