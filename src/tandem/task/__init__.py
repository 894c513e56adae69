"""The long-horizon bin task: layouts, metrics, the asynchronous executor, schedules."""
