"""A study: one corridor, many days, one set of options (issue 28; the paper's Results on I-24).

- :mod:`ccong.study.days`: days from fields folders or station files (split by date), dated, checked against
  one corridor;
- :mod:`ccong.study.run`: per day calibrate -> fit report -> quality flag -> analysis (or CC 0 without
  congestion), in a process pool, each day cached under a content key;
- :mod:`ccong.study.summary`: the day table, the TTS-weighted mean CC, the correlation, the pair, the yearly
  figure;
- :mod:`ccong.study.report`: CSV, JSON and one offline HTML report.

The engine side of ``ccong study``; it imports nothing of the web, the database or the queue, so the service
can run a study's days as its own jobs with the same functions (``run_day`` takes plain data).
"""
