# scancell: one image for every component (planner, simulators, recorder); the command picks one.
FROM python:3.11-slim
RUN apt-get update && apt-get install -y --no-install-recommends libusb-1.0-0 libgomp1 && rm -rf /var/lib/apt/lists/*
WORKDIR /opt/scancell
COPY pyproject.toml README.md ./
COPY cell ./cell
COPY service ./service
COPY scanner_sim ./scanner_sim
COPY schemas ./schemas
COPY examples ./examples
RUN pip install --no-cache-dir .
# compile numba's kernels into their on-disk cache now, so no container pays it on its first task
RUN scancell warmup
ENTRYPOINT ["scancell"]
CMD ["--help"]
