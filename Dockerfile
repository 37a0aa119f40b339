# scancell: one image for every component (planner, simulators, recorder); the command picks one.
FROM python:3.11-slim
RUN apt-get update && apt-get install -y --no-install-recommends libusb-1.0-0 libgomp1 && rm -rf /var/lib/apt/lists/*
WORKDIR /opt/scancell
COPY pyproject.toml README.md ./
COPY requirements ./requirements
# exactly the tested set: every package at the lock's version and hash (make lock regenerates it)
RUN pip install --no-cache-dir --require-hashes --no-deps -r requirements/lock.txt
COPY cell ./cell
COPY service ./service
COPY scanner_sim ./scanner_sim
COPY schemas ./schemas
COPY examples ./examples
RUN pip install --no-cache-dir --no-deps --no-build-isolation . && pip check
# compile numba's kernels into their on-disk cache now, so no container pays it on its first task
RUN scancell warmup
ENTRYPOINT ["scancell"]
CMD ["--help"]
