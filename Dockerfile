# ccong service image: the API (`ccong serve`) and the Celery worker share it.
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1
WORKDIR /app
# gcc: the screen compiles its window functions (optimize/compiled.py; without it they run interpreted, slower)
RUN apt-get update && apt-get install -y --no-install-recommends curl gcc libc6-dev && rm -rf /var/lib/apt/lists/*
COPY pyproject.toml README.md* ./
COPY backend backend
COPY worker worker
RUN pip install -e .
COPY migrations migrations
COPY alembic.ini ./
COPY frontend frontend
RUN useradd --create-home ccong
USER ccong
EXPOSE 8000
CMD ["ccong", "serve", "--host", "0.0.0.0", "--port", "8000"]
