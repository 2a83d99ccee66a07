import httpx

from services.retrieval.api import create_app


async def test_health_and_live_services():
    async def alive_keys():
        return ["causalnav/r1/alive/graph", "causalnav/r1/alive/retrieval"]

    app = create_app(alive_keys, uptime=lambda: 12.5)
    async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://test") as client:
        health = await client.get("/healthz")
        assert health.status_code == 200
        assert health.json() == {"service": "retrieval", "status": "ok", "uptime_s": 12.5}
        services = await client.get("/v1/services")
        assert services.json() == [{"robot": "r1", "service": "graph"}, {"robot": "r1", "service": "retrieval"}]
        assert (await client.get("/nope")).status_code == 404
        assert "/v1/services" in (await client.get("/openapi.json")).json()["paths"]
